/* rrsea-bench report charts: line and point charts on a canvas, with zoom (drag a box;
   double-click resets), hover values (nearest sample) and series toggled from the legend.
   No network, no library: the page carries this file and its data inline. Each chart's data is
   a <script type="application/json" id="chart-data-ID"> block: float32 arrays in base64. */
(function () {
  "use strict";
  const COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#17becf", "#7f7f7f"];
  const PAD = { left: 64, right: 16, top: 12, bottom: 40 };

  function decode(b64) {
    const bin = atob(b64);
    const bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    return new Float32Array(bytes.buffer);
  }

  function extent(arrays, log) {
    let lo = Infinity, hi = -Infinity;
    for (const a of arrays) {
      for (let i = 0; i < a.length; i++) {
        const v = a[i];
        if (!isFinite(v) || (log && v <= 0)) continue;
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    }
    if (!isFinite(lo)) return [0, 1];
    if (lo === hi) return log ? [lo / 2, hi * 2] : [lo - 1, hi + 1];
    if (log) return [lo, hi];
    const m = (hi - lo) * 0.04;
    return [lo - m, hi + m];
  }

  function ticks(lo, hi, log) {
    if (log) {
      const out = [];
      for (let e = Math.floor(Math.log10(lo)); e <= Math.ceil(Math.log10(hi)); e++) {
        for (const k of [1, 2, 5]) {
          const v = k * Math.pow(10, e);
          if (v >= lo && v <= hi) out.push(v);
        }
      }
      return out;
    }
    const raw = (hi - lo) / 6, p = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 2.5, 5, 10].map((k) => k * p).find((s) => s >= raw);
    const out = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
    return out;
  }

  function fmt(v) {
    if (!isFinite(v)) return "—";
    const a = Math.abs(v);
    return a !== 0 && (a < 1e-3 || a >= 1e5) ? v.toExponential(3) : String(Number(v.toPrecision(4)));
  }

  class Chart {
    constructor(figure, spec) {
      this.figure = figure;
      this.spec = spec;
      this.x = decode(spec.x);
      this.series = spec.series.map((s, i) => ({ label: s.label, y: decode(s.y), style: s.style || "line",
        colour: s.colour || COLOURS[i % COLOURS.length], dash: s.dash || [], shown: true }));
      this.canvas = figure.querySelector("canvas");
      this.readout = figure.querySelector(".readout");
      this.legend = figure.querySelector(".legend");
      this.home = this.fullView();
      this.view = this.home;
      this.drag = null;
      this.hover = null;
      this.buildLegend();
      this.listen();
      this.draw();
      figure.dataset.points = String(this.x.length);
      figure.dataset.rendered = "1";
    }

    fullView() {
      const xs = extent([this.x], this.spec.log_x);
      const ys = extent(this.series.filter((s) => s.shown).map((s) => s.y), false);
      return { x0: xs[0], x1: xs[1], y0: ys[0], y1: ys[1] };
    }

    buildLegend() {
      this.legend.textContent = "";
      this.series.forEach((s) => {
        const item = document.createElement("button");
        item.type = "button";
        item.className = "legend-item";
        item.title = "show or hide";
        const swatch = document.createElement("span");
        swatch.className = "swatch";
        swatch.style.background = s.colour;
        item.append(swatch, document.createTextNode(" " + s.label));
        item.addEventListener("click", () => {
          s.shown = !s.shown;
          item.classList.toggle("off", !s.shown);
          this.draw();
        });
        this.legend.append(item);
      });
    }

    size() {
      const w = Math.max(200, this.canvas.clientWidth), h = Math.max(150, this.canvas.clientHeight);
      const r = window.devicePixelRatio || 1;
      if (this.canvas.width !== Math.round(w * r) || this.canvas.height !== Math.round(h * r)) {
        this.canvas.width = Math.round(w * r);
        this.canvas.height = Math.round(h * r);
      }
      return { w, h, r };
    }

    px(v) {   // x data -> css pixel
      const { x0, x1 } = this.view, lw = this.plotW;
      if (this.spec.log_x) return PAD.left + (Math.log10(v) - Math.log10(x0)) / (Math.log10(x1) - Math.log10(x0)) * lw;
      return PAD.left + (v - x0) / (x1 - x0) * lw;
    }

    py(v) {
      const { y0, y1 } = this.view;
      return PAD.top + (1 - (v - y0) / (y1 - y0)) * this.plotH;
    }

    unpx(p) {
      const { x0, x1 } = this.view, f = (p - PAD.left) / this.plotW;
      if (this.spec.log_x) return Math.pow(10, Math.log10(x0) + f * (Math.log10(x1) - Math.log10(x0)));
      return x0 + f * (x1 - x0);
    }

    unpy(p) {
      const { y0, y1 } = this.view;
      return y0 + (1 - (p - PAD.top) / this.plotH) * (y1 - y0);
    }

    draw() {
      const { w, h, r } = this.size();
      this.plotW = w - PAD.left - PAD.right;
      this.plotH = h - PAD.top - PAD.bottom;
      const g = this.canvas.getContext("2d");
      g.setTransform(r, 0, 0, r, 0, 0);
      g.clearRect(0, 0, w, h);
      g.font = "11px system-ui, sans-serif";
      g.strokeStyle = "#e4e4e4";
      g.fillStyle = "#333";
      g.lineWidth = 1;
      const v = this.view;
      g.textAlign = "center";
      for (const t of ticks(v.x0, v.x1, this.spec.log_x)) {
        const p = this.px(t);
        g.beginPath(); g.moveTo(p, PAD.top); g.lineTo(p, PAD.top + this.plotH); g.stroke();
        g.fillText(fmt(t), p, PAD.top + this.plotH + 14);
      }
      g.textAlign = "right";
      for (const t of ticks(v.y0, v.y1, false)) {
        const p = this.py(t);
        g.beginPath(); g.moveTo(PAD.left, p); g.lineTo(PAD.left + this.plotW, p); g.stroke();
        g.fillText(fmt(t), PAD.left - 6, p + 4);
      }
      g.textAlign = "center";
      g.fillText(this.spec.x_label, PAD.left + this.plotW / 2, h - 6);
      g.save(); g.translate(12, PAD.top + this.plotH / 2); g.rotate(-Math.PI / 2);
      g.fillText(this.spec.y_label, 0, 0); g.restore();
      g.strokeStyle = "#999";
      g.strokeRect(PAD.left, PAD.top, this.plotW, this.plotH);
      g.save();
      g.beginPath(); g.rect(PAD.left, PAD.top, this.plotW, this.plotH); g.clip();
      for (const s of this.series) {
        if (!s.shown) continue;
        g.strokeStyle = s.colour; g.fillStyle = s.colour; g.lineWidth = 1.2; g.setLineDash(s.dash);
        if (s.style === "points" || s.style === "both") {   // "both": a trend's runs, joined
          const r = s.style === "both" ? 3 : 1.5;
          for (let i = 0; i < this.x.length; i++) {
            if (isFinite(s.y[i]) && isFinite(this.x[i])) g.fillRect(this.px(this.x[i]) - r, this.py(s.y[i]) - r, 2 * r, 2 * r);
          }
          if (s.style === "points") continue;
        }
        g.beginPath();
        let pen = false;
        for (let i = 0; i < this.x.length; i++) {
          const yv = s.y[i], xv = this.x[i];
          if (!isFinite(yv) || !isFinite(xv) || (this.spec.log_x && xv <= 0)) {
            if (s.style !== "both") pen = false;   // a gap in a trace; a trend skips the other series' runs
            continue;
          }
          const X = this.px(xv), Y = this.py(yv);
          if (pen) g.lineTo(X, Y); else { g.moveTo(X, Y); pen = true; }
        }
        g.stroke();
      }
      g.setLineDash([]);
      if (this.hover) {
        g.strokeStyle = "#555"; g.lineWidth = 0.8;
        g.beginPath(); g.moveTo(this.hover.X, PAD.top); g.lineTo(this.hover.X, PAD.top + this.plotH); g.stroke();
        for (const m of this.hover.marks) { g.fillStyle = m.colour; g.beginPath(); g.arc(m.X, m.Y, 3.5, 0, 7); g.fill(); }
      }
      if (this.drag && this.drag.x1 !== undefined) {
        g.fillStyle = "rgba(30,100,200,0.12)"; g.strokeStyle = "rgba(30,100,200,0.6)";
        const x = Math.min(this.drag.x0, this.drag.x1), y = Math.min(this.drag.y0, this.drag.y1);
        g.fillRect(x, y, Math.abs(this.drag.x1 - this.drag.x0), Math.abs(this.drag.y1 - this.drag.y0));
        g.strokeRect(x, y, Math.abs(this.drag.x1 - this.drag.x0), Math.abs(this.drag.y1 - this.drag.y0));
      }
      g.restore();
    }

    nearest(X, Y) {   // the sample nearest the pointer: by x on a time axis, on the screen for an x–y plot
      let best = -1, bestD = Infinity;
      const shown = this.series.filter((s) => s.shown);
      for (let i = 0; i < this.x.length; i++) {
        if (!isFinite(this.x[i])) continue;
        const dx = this.px(this.x[i]) - X;
        let d = dx * dx;
        if (this.spec.kind === "xy") {
          d = Infinity;
          for (const s of shown) if (isFinite(s.y[i])) { const dy = this.py(s.y[i]) - Y; d = Math.min(d, dx * dx + dy * dy); }
        }
        if (d < bestD) { bestD = d; best = i; }
      }
      return best;
    }

    listen() {
      const c = this.canvas;
      const at = (e) => { const b = c.getBoundingClientRect(); return [e.clientX - b.left, e.clientY - b.top]; };
      c.addEventListener("mousedown", (e) => { const [X, Y] = at(e); this.drag = { x0: X, y0: Y }; });
      c.addEventListener("mousemove", (e) => {
        const [X, Y] = at(e);
        if (this.drag) { this.drag.x1 = X; this.drag.y1 = Y; }
        const i = this.nearest(X, Y);
        if (i >= 0) {
          const shown = this.series.filter((s) => s.shown);
          this.hover = { X: this.px(this.x[i]), marks: shown.filter((s) => isFinite(s.y[i]))
            .map((s) => ({ X: this.px(this.x[i]), Y: this.py(s.y[i]), colour: s.colour })) };
          this.readout.textContent = this.spec.x_label + " " + fmt(this.x[i]) + " · " +
            shown.map((s) => s.label + " " + fmt(s.y[i])).join(" · ");
        }
        this.draw();
      });
      c.addEventListener("mouseleave", () => { this.hover = null; this.drag = null; this.draw(); });
      c.addEventListener("mouseup", () => {
        const d = this.drag;
        this.drag = null;
        if (d && d.x1 !== undefined && Math.abs(d.x1 - d.x0) > 4 && Math.abs(d.y1 - d.y0) > 4) {
          const xa = [this.unpx(d.x0), this.unpx(d.x1)].sort((a, b) => a - b);
          const ya = [this.unpy(d.y0), this.unpy(d.y1)].sort((a, b) => a - b);
          this.view = { x0: xa[0], x1: xa[1], y0: ya[0], y1: ya[1] };
          this.figure.dataset.zoomed = "1";
        }
        this.draw();
      });
      c.addEventListener("dblclick", () => { this.view = this.fullView(); delete this.figure.dataset.zoomed; this.draw(); });
      window.addEventListener("resize", () => this.draw());
      window.addEventListener("beforeprint", () => this.draw());
    }
  }

  const charts = {};
  window.rrseaCharts = charts;
  for (const figure of document.querySelectorAll("figure.chart")) {
    const block = document.getElementById("chart-data-" + figure.dataset.chart);
    charts[figure.dataset.chart] = new Chart(figure, JSON.parse(block.textContent));
  }
})();
