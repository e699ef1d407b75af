"""The three page kinds: the dataset overview, a grasp, an evaluation report."""

from __future__ import annotations

import json
from collections import Counter, defaultdict

from .html import counts, link, page, pct, table
from .safe import esc

#: grasps listed under one finding kind before "and N more"
FINDING_LINKS = 40
OVERVIEW = "index.html"
EVALUATION = "evaluation.html"


def nav(catalog, evaluation) -> list[tuple[str, str]]:
    out = [(OVERVIEW, f"dataset {catalog.path.name}")]
    if evaluation is not None:
        out.append((EVALUATION, "evaluation"))
    return out


def _validation_block(catalog, by_file: dict) -> str:
    if catalog.validation_error:
        return f"<p class='bad'>validation failed: {esc(catalog.validation_error)}</p>"
    if catalog.report is None:
        return (
            f"<p class='note'>validation running: {catalog.checked} of {catalog.total or len(catalog.rows)} "
            "grasps checked (this page reloads every 5 s)</p>"
        )
    rep = catalog.report
    kinds: dict[tuple[str, str], list] = defaultdict(list)
    for f in rep.findings:
        kinds[(f.severity, f.code)].append(f)
    parts = [
        f"<p>{rep.grasps_checked} grasps checked: {counts({s: rep.count(s) for s in ('error', 'warn', 'info')})}</p>"
    ]
    for (sev, code), fs in sorted(kinds.items()):
        items = []
        for f in fs[:FINDING_LINKS]:
            row = by_file.get(f.file or "")
            where = link(row.page, f.file) if row else esc(f.file or "the dataset")
            items.append(f"<li>{where}: {esc(f.message)}</li>")
        more = f"<li>and {len(fs) - FINDING_LINKS} more</li>" if len(fs) > FINDING_LINKS else ""
        parts.append(
            f"<details><summary><span class='sev-{esc(sev)}'>{esc(sev)}</span> {esc(code)}: "
            f"{len(fs)}</summary><p class='hint'>{esc(fs[0].hint)}</p><ul>{''.join(items)}{more}</ul></details>"
        )
    return "".join(parts)


def _select(name: str, label: str, values) -> str:
    opts = "".join(f'<option value="{esc(v)}">{esc(v or "(none)")}</option>' for v in values)
    return f'<label>{esc(label)} <select data-filter="{esc(name)}"><option value="*">all</option>{opts}</select></label>'


def overview_page(catalog, evaluation=None, *, live: bool = False) -> str:
    rows = catalog.rows
    by_file = {r.file: r for r in rows}
    objects = Counter(r.label for r in rows if r.readable)
    per_mod = {
        m: Counter(r.label for r in rows if m in r.modalities) for m in ("tactile", "kinesthetic")
    }
    codes = {}
    for r in rows:
        fs = catalog.findings_for(r.file) or []
        codes[r.file] = sorted({f.code for f in fs})
    summary = table(
        ["", ""],
        [
            ["grasps", len(rows)],
            ["unreadable", sum(not r.readable for r in rows)],
            ["objects", len(objects)],
            ["sessions", counts(Counter(r.session_id or "(none)" for r in rows))],
            ["operators", counts(Counter(r.operator or "(none)" for r in rows))],
            ["sources", counts(Counter(r.source for r in rows if r.readable))],
            ["modalities", counts(Counter(m for r in rows for m in r.modalities))],
            ["raw streams", counts(Counter(s for r in rows for s in r.raw_streams))],
        ],
        cls="kv",
        raw_cols=frozenset({1}),
    )
    obj_table = table(
        ["object", "grasps", "tactile", "kinesthetic"],
        [
            [o, n, per_mod["tactile"][o], per_mod["kinesthetic"][o]]
            for o, n in sorted(objects.items())
        ],
    )
    filters = (
        "<div class='filters'>"
        + _select("object", "object", sorted(objects))
        + _select("session", "session", sorted({r.session_id for r in rows}))
        + _select("finding", "finding", sorted({c for cs in codes.values() for c in cs}))
        + " <span id='shown'></span></div>"
    )
    trs = []
    for r in rows:
        attrs = (
            f'data-object="{esc(r.label)}" data-session="{esc(r.session_id)}" '
            f'data-finding="{esc(" ".join(codes[r.file]))}"'
        )
        name = (
            link(r.page, r.file)
            if r.readable
            else esc(r.file) + f" <span class='bad'>{esc(r.problem)}</span>"
        )
        cells = [
            name,
            esc(r.label),
            esc(r.session_id),
            esc(r.operator),
            esc(r.source),
            esc(", ".join(r.modalities)),
            esc(", ".join(codes[r.file])),
        ]
        trs.append(f"<tr {attrs}>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    grasp_table = (
        "<table id='grasps'><thead><tr><th>file</th><th>object</th><th>session</th><th>operator</th>"
        f"<th>source</th><th>modalities</th><th>findings</th></tr></thead><tbody>{''.join(trs)}</tbody></table>"
    )
    body = (
        f"<h1>Dataset {esc(catalog.path.name)}</h1><p class='path'>{esc(catalog.path)}</p>{summary}"
        f"<h2>Validation findings</h2>{_validation_block(catalog, by_file)}"
        f"<h2>Objects</h2>{obj_table}<h2>Grasps</h2>{filters}{grasp_table}"
    )
    refresh = 5 if live and catalog.report is None and not catalog.validation_error else 0
    return page(
        f"haptic view: {catalog.path.name}",
        body,
        up="",
        data={"kind": "overview"},
        nav=nav(catalog, evaluation),
        refresh=refresh,
    )


def _findings_html(fs) -> str:
    if fs is None:
        return "<p class='note'>validation still running; reload for this grasp's findings</p>"
    if not fs:
        return "<p>none</p>"
    return table(
        ["severity", "kind", "message", "what to do"],
        [[f.severity, f.code, f.message, f.hint] for f in fs],
    )


def _predictions_html(d) -> str:
    if d.prediction_error:
        return (
            f"<p class='bad'>the model cannot recognise this grasp: {esc(d.prediction_error)}</p>"
        )
    p = d.predictions
    if p is None:
        return "<p class='note'>no model given (haptic view D --model M)</p>"
    from ..classify.recognise import SHOWN

    rows = [[name] + [f"{c} {100 * v:.0f}%" for c, v in p[name]] for name in SHOWN if name in p]
    known = (
        ""
        if p.get("known", True)
        else f"<p class='bad'>object {esc(p['label'])} is unknown to the model</p>"
    )
    return f"<p>model {esc(p['model'])}</p>{known}" + table(
        ["classifier", "1st", "2nd", "3rd"], rows
    )


def grasp_page(catalog, row, evaluation=None) -> str:
    from ..errors import HapticError

    try:
        d = catalog.detail(row)
    except HapticError as exc:  # damaged since the start, or values the reader refuses
        body = f"<h1>Grasp {esc(row.file)}</h1><p class='bad'>cannot read it: {esc(exc)}</p>"
        return page(
            f"grasp {row.file}",
            body,
            up="../",
            data={"kind": "error"},
            nav=nav(catalog, evaluation),
        )
    i = catalog.rows.index(row)
    near = [
        (j, word)
        for j, word in ((i - 1, "previous"), (i + 1, "next"))
        if 0 <= j < len(catalog.rows)
    ]
    steps = " ".join(
        link("../" + catalog.rows[j].page, f"{word}: {catalog.rows[j].file}")
        for j, word in near
        if catalog.rows[j].readable
    )
    meta = table(["", ""], list(d.meta.items()), cls="kv")
    stats = (
        table(
            [
                "stream",
                "samples",
                "span (s)",
                "rate (Hz)",
                "largest interval (s)",
                "gaps",
                "counter values skipped",
            ],
            [
                [
                    s.name,
                    s.samples,
                    _f(s.span_s, 3),
                    _f(s.rate_hz, 1),
                    _f(s.max_gap_s, 4),
                    s.gaps,
                    "n/a" if s.seq_missing is None else s.seq_missing,
                ]
                for s in d.stats
            ],
        )
        if d.stats
        else "<p class='note'>no raw streams stored in this grasp (an imported grasp keeps only its resampled arrays)</p>"
    )
    sections = "".join(
        f"<details><summary>{esc(k)}</summary><pre>{esc(json.dumps(v, indent=1, default=str))}</pre></details>"
        for k, v in d.sections.items()
    )
    tactile = (
        "<div class='tactile'><canvas id='tactile' width='500' height='280'></canvas>"
        "<canvas id='scale' width='500' height='40'></canvas>"
        "<div><button id='play' type='button'>play</button> "
        "<input id='step' type='range' min='0' max='0' value='0'> <span id='step-label'></span></div>"
        "<p class='hint'>colour: raw sensor units 0..255 (rounded to whole units), the same scale for every step</p></div>"
        if d.data["tactile"]
        else "<p class='note'>no tactile frames in this grasp</p>"
    )
    body = (
        f"<h1>Grasp {esc(row.file)}</h1><p>{steps}</p>{meta}"
        f"<h2>Findings</h2>{_findings_html(catalog.findings_for(row.file))}"
        f"<h2>Recognition (top 3)</h2>{_predictions_html(d)}"
        f"<h2>Tactile frames</h2>{tactile}"
        "<h2>Joint angles over the squeeze (resampled)</h2><canvas class='plot' id='kin' width='760' height='260'></canvas>"
        "<h2>Raw streams</h2><p class='hint'>the shaded band is the squeeze window the arrays were resampled over</p>"
        "<div id='raw'></div>"
        f"<h3>Rates and gaps</h3>{stats}<h2>Metadata and provenance</h2>{sections}"
    )
    return page(f"grasp {row.file}", body, up="../", data=d.data, nav=nav(catalog, evaluation))


def _f(x: float | None, n: int) -> str:
    return "n/a" if x is None else f"{x:.{n}f}"


def evaluation_page(catalog, ev) -> str:
    summary = table(
        ["classifier", "mean rate", "95% CI", "repetitions", "test grasps per repetition"],
        [
            [
                n,
                pct(s["mean"]),
                f"{pct(s['ci95'][0])} .. {pct(s['ci95'][1])}"
                if s["ci95"][0] is not None
                else "n/a",
                s["n_repetitions"],
                s["n_test_per_repetition"],
            ]
            for n, s in ev.summary.items()
        ],
    )
    mats = []
    for name, c in ev.confusion.items():
        head = "".join(f"<th class='rot'>{esc(x)}</th>" for x in c["classes"])
        trs = "".join(
            f"<tr><th>{esc(cls)}</th>"
            + "".join(
                f"<td class='cm' data-v='{0 if v is None else v:.4f}'>{'' if v is None else round(100 * v)}</td>"
                for v in row
            )
            + "</tr>"
            for cls, row in zip(c["classes"], c["matrix"], strict=True)
        )
        mats.append(
            f"<h3>{esc(name)}</h3><table class='confusion'><thead><tr><th>true \\ predicted</th>{head}</tr></thead><tbody>{trs}</tbody></table>"
        )
    objects = sorted({o for s in ev.summary.values() for o in s["recall"]})
    recall = table(
        ["object"] + list(ev.summary),
        [[o] + [pct(s["recall"].get(o)) for s in ev.summary.values()] for o in objects],
    )
    leaks = (
        table(
            ["modality", "most test grasps with a copy in training (any repetition)"],
            list(ev.leaked.items()),
        )
        if ev.leaked
        else "<p>none</p>"
    )
    rates = table(
        ["classifier"] + [f"rep {i + 1}" for i in range(ev.repetitions)],
        [[n] + [pct(x) for x in r] for n, r in ev.rates.items()],
    )
    body = (
        f"<h1>Evaluation</h1><p class='path'>{esc(ev.path)}</p><p>preset {esc(ev.preset)}, {esc(ev.split)}, {ev.repetitions} repetitions</p>"
        f"{summary}<h2>Rates per repetition</h2><canvas class='plot' id='rates' width='760' height='260'></canvas>{rates}"
        f"<h2>Mean confusion matrices</h2><p class='hint'>% of the true object's test grasps, rows true objects</p>{''.join(mats)}"
        f"<h2>Recall per object</h2>{recall}<h2>Leak counts</h2>{leaks}"
        f"<p>objects only in training (never tested): {esc(', '.join(ev.train_only) or 'none')}</p>"
    )
    return page(
        "evaluation",
        body,
        up="",
        data={"kind": "evaluation", "rates": ev.rates},
        nav=nav(catalog, ev),
    )
