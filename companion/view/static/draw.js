"use strict";
// Small SVG helpers for the view: elements, nice ticks, a plot frame with linear scales.
// Nothing is loaded from elsewhere; every chart on the page is drawn with these.

const SVGNS = "http://www.w3.org/2000/svg";

function svgEl(tag, attrs, parent) {
  const e = document.createElementNS(SVGNS, tag);
  if (attrs) setAttrs(e, attrs);
  if (parent) parent.appendChild(e);
  return e;
}

function setAttrs(e, attrs) {
  for (const k in attrs) e.setAttribute(k, attrs[k]);
}

function setText(e, s) {
  if (e.textContent !== s) e.textContent = s;
}

// a step of 1, 2 or 5 x 10^k giving about n intervals over span
function niceStep(span, n) {
  const raw = span / Math.max(1, n);
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  const f = raw / p;
  return (f < 1.5 ? 1 : f < 3 ? 2 : f < 7 ? 5 : 10) * p;
}

function ticks(lo, hi, n) {
  if (!(hi > lo) || !isFinite(lo) || !isFinite(hi)) return [];
  const s = niceStep(hi - lo, n);
  const out = [];
  for (let v = Math.ceil(lo / s) * s; v <= hi + 1e-9 * s && out.length < 50; v += s) out.push(+v.toFixed(10));
  return out;
}

function tickLabel(v, step) {
  const d = step >= 1 ? 0 : Math.min(4, Math.ceil(-Math.log10(step)));
  return v.toFixed(d);
}

// A plot area in an <svg>: margins, linear x/y scales (optionally equal aspect), axes with
// ticks and labels rebuilt only when the size or the domain changed, and named layers.
class Plot {
  constructor(svg, opts) {
    this.svg = svg;
    this.opts = Object.assign({margin: {l: 46, r: 12, t: 8, b: 24}, nx: 6, ny: 4, equal: false,
                               xUnit: "", yUnit: "", xLabels: true, size: null}, opts || {});
    this.grid = svgEl("g", {class: "grid"}, svg);
    Plot.count = (Plot.count || 0) + 1;
    const defs = svgEl("defs", {}, svg);
    const clip = svgEl("clipPath", {id: "plotclip" + Plot.count}, defs);
    this.clipRect = svgEl("rect", {}, clip);
    this.body = svgEl("g", {"clip-path": "url(#plotclip" + Plot.count + ")"}, svg);
    this.layers = {};
    this.key = "";
    this.domain = [0, 1, 0, 1];
  }

  layer(name) {
    if (!this.layers[name]) this.layers[name] = svgEl("g", {class: "layer-" + name}, this.body);
    return this.layers[name];
  }

  path(name, cls) {
    const g = this.layer(name);
    if (!g.firstChild) svgEl("path", {class: cls || name, fill: "none"}, g);
    return g.firstChild;
  }

  // set the domain; returns true when the axes were rebuilt
  setDomain(x0, x1, y0, y1) {
    const r = this.opts.size || this.svg.getBoundingClientRect();
    const m = this.opts.margin;
    let w = Math.max(10, r.width - m.l - m.r), h = Math.max(10, r.height - m.t - m.b);
    if (!(x1 > x0)) x1 = x0 + 1;
    if (!(y1 > y0)) y1 = y0 + 1;
    if (this.opts.equal) {  // same metres per pixel on both axes, centred
      const k = Math.max((x1 - x0) / w, (y1 - y0) / h);
      const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
      x0 = cx - k * w / 2; x1 = cx + k * w / 2; y0 = cy - k * h / 2; y1 = cy + k * h / 2;
    }
    this.domain = [x0, x1, y0, y1];
    this.x0 = m.l; this.y0 = m.t; this.w = w; this.h = h;
    setAttrs(this.clipRect, {x: this.x0 - 8, y: this.y0 - 8, width: w + 16, height: h + 16});
    const key = [r.width, r.height, x0, x1, y0, y1].map((v) => v.toFixed(2)).join(",");
    if (key === this.key) return false;
    this.key = key;
    this.drawAxes();
    return true;
  }

  X(v) { const d = this.domain; return this.x0 + (v - d[0]) / (d[1] - d[0]) * this.w; }
  Y(v) { const d = this.domain; return this.y0 + this.h - (v - d[2]) / (d[3] - d[2]) * this.h; }

  drawAxes() {
    const g = this.grid, o = this.opts, d = this.domain;
    while (g.firstChild) g.removeChild(g.firstChild);
    svgEl("rect", {x: this.x0, y: this.y0, width: this.w, height: this.h, class: "frame"}, g);
    // no more labels than fit: about 70 px per x label, 16 px per y label
    const nx = Math.min(o.nx, this.w / 70), ny = Math.min(o.ny, this.h / 16);
    const xs = ticks(d[0], d[1], nx), ys = ticks(d[2], d[3], ny);
    const sx = niceStep(d[1] - d[0], nx), sy = niceStep(d[3] - d[2], ny);  // the labels' decimals
    for (const v of xs) {
      const x = this.X(v).toFixed(1);
      svgEl("line", {x1: x, x2: x, y1: this.y0, y2: this.y0 + this.h, class: "gridline"}, g);
      if (!o.xLabels) continue;
      const t = svgEl("text", {x: x, y: this.y0 + this.h + 15, class: "ticklabel", "text-anchor": "middle"}, g);
      t.textContent = tickLabel(v, sx);
    }
    for (const v of ys) {
      const y = this.Y(v).toFixed(1);
      svgEl("line", {x1: this.x0, x2: this.x0 + this.w, y1: y, y2: y, class: "gridline"}, g);
      const t = svgEl("text", {x: this.x0 - 5, y: +y + 4, class: "ticklabel", "text-anchor": "end"}, g);
      t.textContent = tickLabel(v, sy);
    }
    if (o.xUnit) {
      const t = svgEl("text", {x: this.x0 + this.w - 4, y: this.y0 + this.h - 5, class: "unitlabel",
                               "text-anchor": "end"}, g);
      t.textContent = o.xUnit;
    }
    if (o.yUnit) {
      const t = svgEl("text", {x: this.x0 + 4, y: this.y0 + 12, class: "unitlabel"}, g);
      t.textContent = o.yUnit;
    }
  }

  // "M x,y L x,y ..." of [[x, y], ...] (points with a null are gaps)
  pathData(points) {
    let s = "", pen = false;
    for (const p of points) {
      if (p[0] == null || p[1] == null || !isFinite(p[0]) || !isFinite(p[1])) { pen = false; continue; }
      s += (pen ? "L" : "M") + this.X(p[0]).toFixed(1) + "," + this.Y(p[1]).toFixed(1);
      pen = true;
    }
    return s || "M0,0";
  }
}

// index of the last element of a sorted array with key(e) <= t (-1 if none)
function lastAtOrBefore(arr, t, key) {
  let lo = 0, hi = arr.length;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (key(arr[mid]) <= t) lo = mid + 1; else hi = mid;
  }
  return lo - 1;
}
