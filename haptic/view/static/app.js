// haptic view: draws the page's data (inert JSON in #page-data) on canvases and filters tables.
// No network, no eval, no innerHTML of data: every text from the dataset goes in as textContent.
"use strict";
(function () {
  const holder = document.getElementById("page-data");
  const data = holder ? JSON.parse(holder.textContent) : {};
  const PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf"];
  // viridis at 9 stops: perceptually even, readable in grey
  const VIRIDIS = [[68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
    [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37]];

  function colour(x) {
    const v = Math.min(1, Math.max(0, x)) * (VIRIDIS.length - 1);
    const i = Math.min(VIRIDIS.length - 2, Math.floor(v));
    const f = v - i;
    return VIRIDIS[i].map((c, k) => Math.round(c + f * (VIRIDIS[i + 1][k] - c)));
  }

  function ticks(lo, hi, n) {
    const span = hi - lo || 1;
    const step0 = span / n;
    const mag = Math.pow(10, Math.floor(Math.log10(step0)));
    const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= step0);
    const out = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(+v.toFixed(10));
    return out;
  }

  // A line plot: series = {t: [...], y: {name: [...]}}; opts.window = [t0, t1] is shaded.
  function plot(canvas, series, opts) {
    const ctx = canvas.getContext("2d");
    const W = canvas.width, H = canvas.height, L = 56, R = 110, T = 22, B = 34;
    const names = Object.keys(series.y);
    let ylo = Infinity, yhi = -Infinity;
    names.forEach((n) => series.y[n].forEach((v) => { if (v !== null) { ylo = Math.min(ylo, v); yhi = Math.max(yhi, v); } }));
    if (!isFinite(ylo)) { ylo = 0; yhi = 1; }
    if (ylo === yhi) { ylo -= 1; yhi += 1; }
    const t = series.t, pad = opts.dots ? 0.5 : 0;
    const tlo = t[0] - pad, thi = (t[t.length - 1] === t[0] && !pad ? t[0] + 1 : t[t.length - 1]) + pad;
    const X = (v) => L + ((v - tlo) / (thi - tlo)) * (W - L - R);
    const Y = (v) => H - B - ((v - ylo) / (yhi - ylo)) * (H - T - B);
    ctx.clearRect(0, 0, W, H);
    ctx.font = "11px sans-serif";
    if (opts.window) {
      ctx.fillStyle = "rgba(255, 200, 0, 0.18)";
      ctx.fillRect(X(opts.window[0]), T, X(opts.window[1]) - X(opts.window[0]), H - T - B);
    }
    ctx.strokeStyle = "#888"; ctx.fillStyle = "#333"; ctx.lineWidth = 1;
    ctx.strokeRect(L, T, W - L - R, H - T - B);
    ticks(ylo, yhi, 5).forEach((v) => { ctx.fillText(String(v), 4, Y(v) + 4); });
    ticks(tlo, thi, 8).forEach((v) => { ctx.fillText(String(v), X(v) - 8, H - B + 14); });
    ctx.fillText(opts.xlabel || "", L, H - 4);
    ctx.fillText(opts.title || "", L, 14);
    names.forEach((n, k) => {
      ctx.strokeStyle = PALETTE[k % PALETTE.length]; ctx.lineWidth = 1.5; ctx.beginPath();
      ctx.fillStyle = ctx.strokeStyle;
      let pen = false;
      series.y[n].forEach((v, i) => {
        if (v === null) { pen = false; return; }
        if (opts.dots) {
          // side by side, so that equal rates of two classifiers stay visible
          ctx.fillRect(X(t[i]) - 3 + 4 * (k - (names.length - 1) / 2), Y(v) - 3, 6, 6);
          return;
        }
        if (pen) ctx.lineTo(X(t[i]), Y(v)); else ctx.moveTo(X(t[i]), Y(v));
        pen = true;
      });
      if (!opts.dots) ctx.stroke();
      ctx.fillText(n, W - R + 8, T + 14 + 16 * k);
    });
  }

  function tactile(d) {
    const [steps, rows, cols] = d.shape;
    const bin = atob(d.b64);
    const bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    const canvas = document.getElementById("tactile");
    const ctx = canvas.getContext("2d");
    const off = document.createElement("canvas");
    off.width = cols; off.height = rows;
    const octx = off.getContext("2d");
    const slider = document.getElementById("step");
    const label = document.getElementById("step-label");
    slider.max = String(steps - 1);
    function draw(s) {
      const img = octx.createImageData(cols, rows);
      for (let i = 0; i < rows * cols; i++) {
        const c = colour(bytes[s * rows * cols + i] / 255);
        img.data.set([c[0], c[1], c[2], 255], 4 * i);
      }
      octx.putImageData(img, 0, 0);
      ctx.imageSmoothingEnabled = false;
      ctx.drawImage(off, 0, 0, canvas.width, canvas.height);
      label.textContent = "step " + (s + 1) + " of " + steps + " (largest value in the grasp: " + d.max + ")";
    }
    const scale = document.getElementById("scale").getContext("2d");
    for (let x = 0; x < 500; x++) {
      const c = colour(x / 499);
      scale.fillStyle = "rgb(" + c.join(",") + ")";
      scale.fillRect(x, 0, 1, 18);
    }
    scale.fillStyle = "#333"; scale.font = "11px sans-serif";
    [0, 64, 128, 192, 255].forEach((v) => scale.fillText(String(v), Math.min(480, (v / 255) * 499), 32));
    slider.addEventListener("input", () => draw(+slider.value));
    let timer = null;
    const button = document.getElementById("play");
    button.addEventListener("click", () => {
      if (timer) { clearInterval(timer); timer = null; button.textContent = "play"; return; }
      button.textContent = "pause";
      timer = setInterval(() => { slider.value = String((+slider.value + 1) % steps); draw(+slider.value); }, 150);
    });
    draw(0);
  }

  const RAW_TITLES = {
    pwm_cmd: "PWM command (fraction of 885)", pwm: "present PWM (fraction of 885)",
    load: "present load (fraction of 1000)", servo_deg: "actuated joints (deg)",
    pot_deg: "distal joints (deg)",
  };

  function grasp() {
    if (data.tactile) tactile(data.tactile);
    const kin = document.getElementById("kin");
    if (data.kinesthetic) {
      const n = data.kinesthetic.length, dur = data.window_duration_s;
      const t = data.kinesthetic.map((_, i) => (dur ? (i * dur) / (n - 1) : i));
      const y = {};
      data.channels.forEach((c, k) => { y[c] = data.kinesthetic.map((r) => r[k]); });
      plot(kin, { t, y }, { title: "joint angles (deg)", xlabel: dur ? "s into the squeeze" : "step" });
    } else {
      kin.replaceWith(Object.assign(document.createElement("p"), { textContent: "no kinesthetic array in this grasp" }));
    }
    const raw = document.getElementById("raw");
    Object.keys(data.raw).forEach((k) => {
      const c = document.createElement("canvas");
      c.width = 760; c.height = 200; c.className = "plot";
      raw.appendChild(c);
      plot(c, data.raw[k], { title: RAW_TITLES[k] || k, window: data.window_s, xlabel: "s since the first sample" });
    });
  }

  function overview() {
    const selects = Array.from(document.querySelectorAll("select[data-filter]"));
    const rows = Array.from(document.querySelectorAll("#grasps tbody tr"));
    const shown = document.getElementById("shown");
    function apply() {
      let n = 0;
      rows.forEach((r) => {
        const ok = selects.every((s) => {
          const want = s.value, key = s.dataset.filter;
          if (want === "*") return true;
          const have = r.dataset[key] || "";
          return key === "finding" ? have.split(" ").includes(want) : have === want;
        });
        r.hidden = !ok;
        if (ok) n++;
      });
      shown.textContent = n + " of " + rows.length + " grasps shown";
    }
    selects.forEach((s) => s.addEventListener("change", apply));
    apply();
  }

  function evaluation() {
    document.querySelectorAll("td.cm").forEach((td) => {
      const v = parseFloat(td.dataset.v);
      td.style.backgroundColor = "rgb(" + colour(v).join(",") + ")";
      td.style.color = v > 0.6 ? "#000" : "#fff";
    });
    const names = Object.keys(data.rates);
    const canvas = document.getElementById("rates");
    if (!names.length) return;
    const y = {}, t = [];
    const reps = Math.max(...names.map((n) => data.rates[n].length));
    for (let i = 0; i < reps; i++) t.push(i + 1);
    names.forEach((n) => { y[n] = t.map((_, i) => (i < data.rates[n].length ? 100 * data.rates[n][i] : null)); });
    plot(canvas, { t, y }, { title: "recognition rate (%) per repetition", xlabel: "repetition", dots: true });
  }

  if (data.kind === "grasp") grasp();
  else if (data.kind === "overview") overview();
  else if (data.kind === "evaluation") evaluation();
  document.body.dataset.ready = "1";
})();
