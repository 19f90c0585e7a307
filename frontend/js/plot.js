// Hand-written canvas time-series charts for the live view and the trial report.
//
// Samples go into a ring of typed arrays (no allocation per sample). Drawing decimates each
// series to the plot's pixel columns (first / min / max / last per column, so peaks survive)
// and strokes it as one path. Charts redraw only when marked dirty; one requestAnimationFrame
// loop (see FrameLoop) serves every chart on the page.

/** Size a canvas's backing store to its CSS box × the device pixel ratio (at most 2);
 *  returns { cssW, cssH, dpr } for drawing in CSS pixels. */
export function fitCanvas(canvas) {
  const r = canvas.getBoundingClientRect();
  const cssW = Math.max(0, Math.round(r.width));
  const cssH = Math.max(0, Math.round(r.height));
  const dpr = Math.min(2, window.devicePixelRatio || 1);
  const w = Math.round(cssW * dpr);
  const h = Math.round(cssH * dpr);
  if (canvas.width !== w || canvas.height !== h) {
    canvas.width = w;
    canvas.height = h;
  }
  return { cssW, cssH, dpr };
}

/** Call `fn` whenever the canvas's box changes size (where ResizeObserver exists). */
export function observeSize(canvas, fn) {
  if (typeof ResizeObserver !== "undefined") new ResizeObserver(fn).observe(canvas);
}

/** Fixed-capacity ring of (t, y_0..y_{n-1}) samples; t must not decrease. */
export class Ring {
  constructor(capacity, nSeries) {
    this.cap = capacity;
    this.t = new Float64Array(capacity);
    this.y = [];
    for (let i = 0; i < nSeries; i++) this.y.push(new Float32Array(capacity));
    this.start = 0;
    this.len = 0;
  }

  clear() {
    this.start = 0;
    this.len = 0;
  }

  push(t, values) {
    let idx;
    if (this.len < this.cap) {
      idx = (this.start + this.len) % this.cap;
      this.len++;
    } else {
      idx = this.start;
      this.start = (this.start + 1) % this.cap;
    }
    this.t[idx] = t;
    const ys = this.y;
    for (let s = 0; s < ys.length; s++) {
      const v = values[s];
      ys[s][idx] = v === null || v === undefined ? NaN : v;
    }
  }

  /** Physical index of logical sample i (0 = oldest). */
  at(i) {
    return (this.start + i) % this.cap;
  }

  /** First logical index whose t >= tq (len if none). */
  lowerBound(tq) {
    let lo = 0;
    let hi = this.len;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (this.t[(this.start + mid) % this.cap] < tq) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }

  lastT() {
    return this.len ? this.t[(this.start + this.len - 1) % this.cap] : NaN;
  }

  firstT() {
    return this.len ? this.t[this.start] : NaN;
  }
}

/** A 1-2-5 step near range / target. */
export function niceStep(range, target) {
  if (!(range > 0) || !Number.isFinite(range)) return 1;
  const raw = range / Math.max(1, target);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const f = raw / mag;
  const m = f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10;
  return m * mag;
}

function formatTick(v, step) {
  const digits = step >= 1 ? 0 : Math.min(6, Math.ceil(-Math.log10(step) - 1e-9));
  const s = v.toFixed(digits);
  return s === "-0" ? "0" : s;
}

/**
 * Tick labels for a quantity in SI base units (volts): the prefix follows the tick step, so
 * an axis of envelopes reads "120 µV", "0.5 mV", never a cut "0.000001".
 */
export function siTick(unit) {
  return (v, step) => {
    const s = Math.abs(step) || Math.abs(v) || 1;
    // the largest unit in which one tick step is at least 0.1 (0.5 mV, not 500 µV)
    const [k, p] = s >= 0.1 ? [1, ""] : s >= 1e-4 ? [1e3, "m"] : [1e6, "µ"];
    const x = v * k;
    const st = s * k;
    const digits = st >= 1 ? 0 : Math.min(3, Math.ceil(-Math.log10(st) - 1e-9));
    let txt = x.toFixed(digits);
    if (/^-0(\.0*)?$/.test(txt)) txt = txt.slice(1);
    return `${txt} ${p}${unit}`;
  };
}

const PAD = { left: 54, right: 12, top: 10, bottom: 24 };

/**
 * Time-series chart on a <canvas>.
 * opts: series [{label, color, width, dash}], capacity, windowS (null: fit the data),
 * y: {min, max} fixed or {auto: true, minSpan, includeZero}, yTicks (fixed tick step),
 * yFormat(v, step) for tick labels (siTick(unit) for SI quantities), xLabel.
 * y.emptySpan: the range shown while there is no data (default 0..1).
 */
export class Chart {
  constructor(canvas, opts) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.series = opts.series;
    this.windowS = opts.windowS === undefined ? 60 : opts.windowS;
    this.y = opts.y || { auto: true };
    this.yTicks = opts.yTicks || null;
    this.yFormat = opts.yFormat || null;
    this.xLabel = opts.xLabel || "t (s)";
    // "minmax" keeps every peak (default); "mean" draws the per-column mean, for noisy envelopes
    this.decimate = opts.decimate || "minmax";
    this.ring = new Ring(opts.capacity || 4096, this.series.length);
    this.overlays = { bands: [], hlines: [], vlines: [], xspans: [] };
    this.dirty = true;
    this.cssW = 0;
    this.cssH = 0;
    this.dpr = 1;
    this.lastPoints = -1;
    this.lastSamples = -1;
    this.visible = this.series.map(() => true);
    observeSize(canvas, () => this.measure());
    this.measure();
  }

  measure() {
    Object.assign(this, fitCanvas(this.canvas));
    this.dirty = true;
  }

  push(t, values) {
    this.ring.push(t, values);
    this.dirty = true;
  }

  clear() {
    this.ring.clear();
    this.overlays = { bands: [], hlines: [], vlines: [], xspans: [] };
    this.dirty = true;
  }

  /** Replace the data by whole arrays (report plots); the ring grows to fit. */
  setData(t, ys) {
    const n = t.length;
    this.ring = new Ring(Math.max(1, n), this.series.length);
    const ring = this.ring;
    ring.t.set(t);
    for (let s = 0; s < this.series.length; s++) ring.y[s].set(ys[s]);
    ring.len = n;
    this.dirty = true;
  }

  setOverlays(o) {
    this.overlays = {
      bands: o.bands || [],
      hlines: o.hlines || [],
      vlines: o.vlines || [],
      xspans: o.xspans || [],
    };
    this.dirty = true;
  }

  xRange() {
    const ring = this.ring;
    if (!ring.len) return [0, this.windowS || 1];
    const tLast = ring.lastT();
    if (this.windowS) {
      // until the window fills, the data starts at the left edge; then it scrolls
      const t1 = Math.max(tLast, ring.firstT() + this.windowS);
      return [t1 - this.windowS, t1];
    }
    const t0 = ring.firstT();
    return [t0, tLast > t0 ? tLast : t0 + 1];
  }

  yRange(i0, i1) {
    const y = this.y;
    if (!y.auto) return [y.min, y.max];
    let lo = Infinity;
    let hi = -Infinity;
    const ring = this.ring;
    for (let s = 0; s < this.series.length; s++) {
      if (!this.visible[s]) continue;
      const ys = ring.y[s];
      for (let i = i0; i < i1; i++) {
        const v = ys[(ring.start + i) % ring.cap];
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    }
    for (const b of this.overlays.bands) {
      lo = Math.min(lo, b.y0);
      hi = Math.max(hi, b.y1);
    }
    for (const l of this.overlays.hlines) {
      lo = Math.min(lo, l.y);
      hi = Math.max(hi, l.y);
    }
    if (!Number.isFinite(lo) || !Number.isFinite(hi)) return [0, y.emptySpan || 1]; // no data yet
    if (y.includeZero) {
      lo = Math.min(lo, 0);
      hi = Math.max(hi, 0);
    }
    const minSpan = y.minSpan || 1e-9;
    if (hi - lo < minSpan) {
      const c = (hi + lo) / 2;
      lo = y.includeZero && lo >= 0 ? 0 : c - minSpan / 2;
      hi = lo + minSpan;
    }
    const pad = (hi - lo) * 0.08;
    if (!(y.includeZero && lo === 0)) lo -= pad;
    hi += pad;
    return [lo, hi];
  }

  /** Redraw if dirty (or forced). Returns the number of vertices stroked for series 0. */
  draw(force = false) {
    if (!this.dirty && !force) return this.lastPoints;
    this.dirty = false;
    const { ctx, cssW: W, cssH: H, dpr } = this;
    if (W < 40 || H < 40) return 0;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, W, H);

    const ring = this.ring;
    const [x0, x1] = this.xRange();
    let i0 = ring.lowerBound(x0);
    if (i0 > 0) i0--; // one sample left of the edge keeps the line attached to the axis
    const i1 = ring.len;
    const [y0, y1] = this.yRange(Math.min(i0 + 1, i1), i1);

    const pl = PAD.left;
    const pt = PAD.top;
    const pw = W - PAD.left - PAD.right;
    const ph = H - PAD.top - PAD.bottom;
    const sx = pw / (x1 - x0);
    const sy = ph / (y1 - y0);
    const X = (t) => pl + (t - x0) * sx;
    const Y = (v) => pt + (y1 - v) * sy;

    // grid and ticks
    ctx.font = "11px system-ui, sans-serif";
    ctx.lineWidth = 1;
    ctx.strokeStyle = "#e6eaf0";
    ctx.fillStyle = "#5b6878";
    const ys = this.yTicks || niceStep(y1 - y0, Math.max(2, Math.floor(ph / 42)));
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    ctx.beginPath();
    for (let v = Math.ceil(y0 / ys) * ys; v <= y1 + ys * 1e-6; v += ys) {
      const yy = Math.round(Y(v)) + 0.5;
      ctx.moveTo(pl, yy);
      ctx.lineTo(pl + pw, yy);
      ctx.fillText(this.yFormat ? this.yFormat(v, ys) : formatTick(v, ys), pl - 6, yy);
    }
    const xs = niceStep(x1 - x0, Math.max(2, Math.floor(pw / 90)));
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (let v = Math.ceil(x0 / xs) * xs; v <= x1 + xs * 1e-6; v += xs) {
      const xx = Math.round(X(v)) + 0.5;
      ctx.moveTo(xx, pt);
      ctx.lineTo(xx, pt + ph);
      ctx.fillText(formatTick(v, xs), xx, pt + ph + 5);
    }
    ctx.stroke();
    ctx.textAlign = "right";
    ctx.fillStyle = "#8593a3";
    ctx.fillText(this.xLabel, pl - 6, pt + ph + 9);

    ctx.save();
    ctx.beginPath();
    ctx.rect(pl, pt, pw, ph);
    ctx.clip();

    // overlays below the data
    for (const s of this.overlays.xspans) {
      ctx.fillStyle = s.fill;
      const a = Math.max(pl, X(s.t0));
      const b = Math.min(pl + pw, X(s.t1));
      if (b > a) ctx.fillRect(a, pt, b - a, ph);
    }
    for (const b of this.overlays.bands) {
      ctx.fillStyle = b.fill;
      const ta = b.t0 === undefined ? x0 : b.t0;
      const tb = b.t1 === undefined ? x1 : b.t1;
      const a = Math.max(pl, X(ta));
      const c = Math.min(pl + pw, X(tb));
      if (c > a) ctx.fillRect(a, Y(b.y1), c - a, Y(b.y0) - Y(b.y1));
      if (b.stroke) {
        ctx.strokeStyle = b.stroke;
        ctx.setLineDash([4, 4]);
        ctx.beginPath();
        ctx.moveTo(a, Math.round(Y(b.y1)) + 0.5);
        ctx.lineTo(c, Math.round(Y(b.y1)) + 0.5);
        ctx.moveTo(a, Math.round(Y(b.y0)) + 0.5);
        ctx.lineTo(c, Math.round(Y(b.y0)) + 0.5);
        ctx.stroke();
        ctx.setLineDash([]);
      }
    }
    for (const l of this.overlays.hlines) {
      ctx.strokeStyle = l.color;
      ctx.lineWidth = l.width || 1.5;
      ctx.setLineDash(l.dash || []);
      ctx.beginPath();
      const yy = Math.round(Y(l.y)) + 0.5;
      ctx.moveTo(pl, yy);
      ctx.lineTo(pl + pw, yy);
      ctx.stroke();
      ctx.setLineDash([]);
    }

    // series: one path each, decimated to device pixel columns
    const cols = Math.max(1, Math.floor(pw * dpr));
    const colScale = cols / (x1 - x0);
    let points0 = 0;
    for (let s = 0; s < this.series.length; s++) {
      if (!this.visible[s]) continue;
      const spec = this.series[s];
      ctx.strokeStyle = spec.color;
      ctx.lineWidth = spec.width || 1.6;
      ctx.lineJoin = "round";
      ctx.setLineDash(spec.dash || []);
      ctx.beginPath();
      const n = this.strokeSeries(ring, ring.y[s], i0, i1, x0, colScale, X, Y, cols);
      ctx.stroke();
      if (s === 0) points0 = n;
    }
    ctx.setLineDash([]);

    for (const l of this.overlays.vlines) {
      const xx = Math.round(X(l.t)) + 0.5;
      ctx.strokeStyle = l.color;
      ctx.lineWidth = 1.5;
      ctx.setLineDash(l.dash || [5, 3]);
      ctx.beginPath();
      ctx.moveTo(xx, pt);
      ctx.lineTo(xx, pt + ph);
      ctx.stroke();
      ctx.setLineDash([]);
      if (l.label) {
        ctx.fillStyle = l.color;
        ctx.font = "600 11px system-ui, sans-serif";
        ctx.textBaseline = "top";
        const left = xx > pl + pw - 120;
        ctx.textAlign = left ? "right" : "left";
        ctx.fillText(l.label, xx + (left ? -5 : 5), pt + 4);
      }
    }
    for (const l of this.overlays.hlines) {
      if (!l.label) continue;
      ctx.fillStyle = l.color;
      ctx.font = "600 11px system-ui, sans-serif";
      ctx.textAlign = "left";
      ctx.textBaseline = "bottom";
      ctx.fillText(l.label, pl + 6, Y(l.y) - 3);
    }
    ctx.restore();

    ctx.strokeStyle = "#b9c2ce";
    ctx.lineWidth = 1;
    ctx.strokeRect(pl + 0.5, pt + 0.5, pw - 1, ph - 1);

    const samples = i1 - i0;
    if (points0 !== this.lastPoints) {
      this.canvas.dataset.points = String(points0);
      this.lastPoints = points0;
    }
    if (samples !== this.lastSamples) {
      this.canvas.dataset.samples = String(samples);
      this.lastSamples = samples;
    }
    return points0;
  }

  /** Add one series to the current path; returns the number of vertices. */
  strokeSeries(ring, yArr, i0, i1, x0, colScale, X, Y, cols) {
    const { start, cap, t } = ring;
    const n = i1 - i0;
    let count = 0;
    let pen = false;
    if (n <= cols * 2) {
      for (let i = i0; i < i1; i++) {
        const k = (start + i) % cap;
        const v = yArr[k];
        if (v !== v) {
          pen = false;
          continue;
        }
        const x = X(t[k]);
        const y = Y(v);
        if (pen) this.ctx.lineTo(x, y);
        else this.ctx.moveTo(x, y);
        pen = true;
        count++;
      }
      return count;
    }
    const ctx = this.ctx;
    const invScale = 1 / colScale;
    let col = -1;
    let first = 0;
    let last = 0;
    let mn = 0;
    let mx = 0;
    let have = false;
    const meanMode = this.decimate === "mean";
    let sum = 0;
    let cnt = 0;
    const flush = () => {
      const xc = X(x0 + (col + 0.5) * invScale);
      if (meanMode) {
        const ym = Y(sum / cnt);
        if (pen) ctx.lineTo(xc, ym);
        else ctx.moveTo(xc, ym);
        pen = true;
        count++;
        return;
      }
      const yf = Y(first);
      if (pen) ctx.lineTo(xc, yf);
      else ctx.moveTo(xc, yf);
      pen = true;
      ctx.lineTo(xc, Y(mn));
      ctx.lineTo(xc, Y(mx));
      ctx.lineTo(xc, Y(last));
      count += 4;
    };
    for (let i = i0; i < i1; i++) {
      const k = (start + i) % cap;
      const v = yArr[k];
      if (v !== v) {
        if (have) flush();
        have = false;
        pen = false;
        continue;
      }
      const c = Math.floor((t[k] - x0) * colScale);
      if (c !== col) {
        if (have) flush();
        col = c;
        first = mn = mx = last = v;
        sum = v;
        cnt = 1;
        have = true;
      } else {
        sum += v;
        cnt++;
        if (v < mn) mn = v;
        if (v > mx) mx = v;
        last = v;
      }
    }
    if (have) flush();
    return count;
  }
}

/**
 * One requestAnimationFrame loop for all charts and canvases of a page. Each drawable has
 * draw(force). With `always` set (benchmark), every frame redraws everything.
 */
export class FrameLoop {
  constructor() {
    this.items = new Set();
    this.always = false;
    this.frames = 0;
    this.drawMs = [];
    this.running = false;
    this.onFrame = null;
    this.tick = this.tick.bind(this);
  }

  add(item) {
    this.items.add(item);
    this.start();
    return item;
  }

  remove(item) {
    this.items.delete(item);
  }

  start() {
    if (this.running) return;
    this.running = true;
    requestAnimationFrame(this.tick);
  }

  stop() {
    this.running = false;
  }

  tick(now) {
    if (!this.running) return;
    const t0 = performance.now();
    for (const it of this.items) it.draw(this.always);
    const dt = performance.now() - t0;
    this.frames++;
    if (this.always) {
      this.drawMs.push(dt);
      if (this.drawMs.length > 4000) this.drawMs.shift();
    }
    if (this.onFrame) this.onFrame(now);
    requestAnimationFrame(this.tick);
  }
}
