"""One grasp's page values: metadata, arrays for the scripts, stream rates, findings, top-3."""

from __future__ import annotations

import base64
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..grasp import KINESTHETIC_CHANNELS
from .streams import StreamStats, stream_stats, thin

#: raw samples drawn per plot (the rates and gaps use every sample)
PLOT_SAMPLES = 4000


@dataclass
class GraspDetail:
    row: Any  #: catalog.GraspRow
    meta: dict[str, str]
    sections: dict[str, dict]  #: ep, rig, resample, provenance, notes (JSON from the file)
    stats: list[StreamStats]
    predictions: dict | None
    prediction_error: str = ""
    data: dict[str, Any] = field(default_factory=dict)  #: what the page scripts draw


def _tactile(t: np.ndarray) -> dict:
    # whole raw units (0..255) as bytes: a third of the JSON's size; the page says so
    q = np.clip(np.rint(t), 0, 255).astype(np.uint8)
    return {
        "shape": list(q.shape),
        "b64": base64.b64encode(q.tobytes()).decode("ascii"),
        "max": int(q.max()) if q.size else 0,
    }


def _series(t: np.ndarray, t0: float, ys: dict[str, np.ndarray]) -> dict:
    s = thin(len(t), PLOT_SAMPLES)
    return {
        "t": np.round(np.asarray(t, np.float64)[s] - t0, 5).tolist(),
        "y": {k: np.round(np.asarray(v, np.float64)[s], 4).tolist() for k, v in ys.items()},
    }


def _raw(g) -> tuple[dict, list[StreamStats], list[float] | None]:
    res = g.resample or {}
    ws, we = res.get("window_start_s"), res.get("window_end_s")
    starts = [
        s.t_s[0] for s in (g.commands, g.servos, g.potentiometers) if s is not None and len(s.t_s)
    ]
    t0 = float(min(starts)) if starts else 0.0
    window = (
        [float(ws) - t0, float(we) - t0]
        if isinstance(ws, float) and isinstance(we, float)
        else None
    )
    plots: dict[str, dict] = {}
    stats: list[StreamStats] = []
    if g.commands is not None:
        stats.append(stream_stats("commands", g.commands.t_s))
        p = g.commands.pwm_frac
        plots["pwm_cmd"] = _series(g.commands.t_s, t0, {"left": p[:, 0], "right": p[:, 1]})
    if g.servos is not None:
        s = g.servos
        stats.append(stream_stats("servos", s.t_s, s.seq))
        plots["servo_deg"] = _series(
            s.t_s, t0, {"theta_al": s.position_deg[:, 0], "theta_ar": s.position_deg[:, 1]}
        )
        plots["pwm"] = _series(s.t_s, t0, {"left": s.pwm_frac[:, 0], "right": s.pwm_frac[:, 1]})
        plots["load"] = _series(s.t_s, t0, {"left": s.load_frac[:, 0], "right": s.load_frac[:, 1]})
    if g.potentiometers is not None:
        p = g.potentiometers
        stats.append(stream_stats("potentiometers", p.t_s, p.seq))
        plots["pot_deg"] = _series(
            p.t_s, t0, {"theta_2l": p.angle_deg[:, 0], "theta_2r": p.angle_deg[:, 1]}
        )
    if g.tactile_raw is not None:
        stats.append(stream_stats("tactile", g.tactile_raw.t_s, g.tactile_raw.seq))
    return plots, stats, window


def grasp_detail(catalog, row) -> GraspDetail:
    g = catalog.grasp(row)
    plots, stats, window = _raw(g)
    res = g.resample or {}
    data: dict[str, Any] = {
        "kind": "grasp",
        "channels": list(KINESTHETIC_CHANNELS),
        "kinesthetic": None
        if g.kinesthetic is None
        else np.round(g.kinesthetic.astype(np.float64), 4).tolist(),
        "tactile": None if g.tactile is None else _tactile(g.tactile),
        "window_s": window,
        "window_duration_s": res.get("window_duration_s"),
        "raw": plots,
    }
    preds, why = None, ""
    rec = catalog.recogniser
    if rec is not None:
        try:
            preds = rec.recognise(g)
        except Exception as exc:  # noqa: BLE001 -- a model that cannot read this grasp: said on the page
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    meta = {
        "label": g.label,
        "uuid": g.uuid,
        "file": row.file,
        "source": g.source,
        "session": g.session_id,
        "operator": g.operator,
        "started (UTC)": g.started_utc,
        "software": g.software_version,
        "modalities": ", ".join(g.modalities) or "none",
    }
    sections = {
        "provenance": g.provenance,
        "EP": g.ep,
        "resampling": g.resample,
        "rig": g.rig,
        "notes": g.notes,
    }
    return GraspDetail(row, meta, sections, stats, preds, why, data)
