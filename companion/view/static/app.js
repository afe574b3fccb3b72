"use strict";
// uav-vlc view: the page. Data come from /api/stream (Server-Sent Events: "history" once and
// after a new flight, "append" with new records, "state" at the tick rate) and, for the
// replay slider, from /api/state?t=T. Everything is drawn here and in draw.js (SVG).

const $ = (id) => document.getElementById(id);
const MAX_TRACK = 20000;  // points kept on the page (older ones thinned)
const USER_COLOURS = ["#58a6ff", "#f778ba", "#3fd0c9", "#e3b341", "#a371f7", "#ff9d3c", "#7ee787", "#ffa198"];
const ACTIVE = new Set(["takeoff", "prestream", "to_start", "mission", "returning", "stopping", "landing"]);

// what the page received (read by the browser tests and handy in the console)
window.viewStats = {histories: 0, appends: 0, states: 0};

const S = {
  mission: {}, track: [], slots: [], events: [], tFirst: null, tLast: null, endedT: null,
  box: null,          // [xmin, xmax, ymin, ymax] of the track (for the flight zoom)
  latest: null,       // newest streamed state
  state: null,        // the state shown (latest while live, else the replay's)
  live: true, playing: false, playT: 0, playWall: 0, lastFetch: 0,
  fetching: false, pendingT: null,
  connected: false, lastMsg: 0, zoomFence: false,
  veh: {from: null, to: null, t0: 0, dur: 200},
  dirty: true,
};

// ------------------------------------------------------------------ formatting
function f(v, d) { return v == null || !isFinite(v) ? "–" : Number(v).toFixed(d); }
function u(v, d, unit) { const s = f(v, d); return s === "–" ? s : s + "\u2009" + unit; }
function words(s) { return s == null ? "–" : String(s).replace(/_/g, " "); }
function setCls(e, cls) { e.className = cls; }
function cell(id, cls) { setCls($(id), "cell " + (cls || "")); }

// ------------------------------------------------------------------ data in
function connect() {
  const es = new EventSource("/api/stream");
  es.addEventListener("history", (e) => onHistory(JSON.parse(e.data)));
  es.addEventListener("append", (e) => onAppend(JSON.parse(e.data)));
  es.addEventListener("state", (e) => onState(JSON.parse(e.data)));
  es.onopen = () => { S.connected = true; S.lastMsg = Date.now(); S.dirty = true; };
  es.onerror = () => {
    S.connected = false; S.dirty = true;
    if (es.readyState === EventSource.CLOSED) {  // refused (e.g. 503): try again ourselves
      setTimeout(connect, 3000);
    }
  };
}

function growBox(p) {
  if (p == null || p[1] == null || p[2] == null) return;
  const b = S.box || [p[1], p[1], p[2], p[2]];
  S.box = [Math.min(b[0], p[1]), Math.max(b[1], p[1]), Math.min(b[2], p[2]), Math.max(b[3], p[2])];
}

function onHistory(h) {
  window.viewStats.histories += 1;
  S.mission = h.mission || {};
  S.track = h.track || [];
  S.slots = h.slots || [];
  S.events = h.events || [];
  S.tFirst = h.t_first_s; S.tLast = h.t_last_s; S.endedT = h.ended_t_s;
  S.box = null;
  for (const p of S.track) growBox(p);
  S.lastMsg = Date.now();
  S.dirty = true;
}

function onAppend(a) {
  window.viewStats.appends += 1;
  if (a.mission) S.mission = a.mission;
  if (a.ended_t_s !== undefined) S.endedT = a.ended_t_s;
  for (const p of a.track || []) { S.track.push(p); growBox(p); }
  for (const s of a.slots || []) S.slots.push(s);
  for (const e of a.events || []) S.events.push(e);
  if (S.track.length > MAX_TRACK) {  // thin the older half to every second point
    const half = S.track.length >> 1;
    S.track = S.track.slice(0, half).filter((_, i) => i % 2 === 0).concat(S.track.slice(half));
  }
  const last = S.track.length ? S.track[S.track.length - 1][0] : null;
  if (last != null) S.tLast = Math.max(S.tLast == null ? last : S.tLast, last);
  if (S.tFirst == null && S.track.length) S.tFirst = S.track[0][0];
  S.lastMsg = Date.now();
  S.dirty = true;
}

function onState(st) {
  window.viewStats.states += 1;
  S.latest = st;
  S.lastMsg = Date.now();
  S.connected = true;
  if (st.t_s != null) S.tLast = Math.max(S.tLast == null ? st.t_s : S.tLast, st.t_s);
  if (S.live) show(st);
  S.dirty = true;
}

function show(st) {
  const p = st.position_m;
  if (p) {
    const now = performance.now();
    S.veh.from = S.veh.to ? vehAt(now) : p;
    S.veh.to = p;
    S.veh.t0 = now;
    S.veh.dur = S.live ? 1000 / ((st.view && st.view.rate_hz) || 5) : 0;
  }
  S.state = st;
  S.dirty = true;
}

function vehAt(now) {
  const v = S.veh;
  if (!v.to) return null;
  const k = v.dur > 0 ? Math.min(1, (now - v.t0) / v.dur) : 1;
  return v.to.map((x, i) => v.from[i] + (x - v.from[i]) * k);
}

function requestState(t) {
  if (S.fetching) { S.pendingT = t; return; }
  S.fetching = true;
  S.lastFetch = performance.now();
  fetch("/api/state?t=" + encodeURIComponent(t.toFixed(3)), {cache: "no-store"})
    .then((r) => (r.ok ? r.json() : null))
    .then((st) => { if (st && !S.live) show(st); })
    .catch(() => { S.connected = false; })
    .finally(() => {
      S.fetching = false;
      if (S.pendingT != null) { const t2 = S.pendingT; S.pendingT = null; requestState(t2); }
    });
}

// ------------------------------------------------------------------ banner
function renderBanner(st) {
  const phase = st ? st.phase : null;
  $("phase").textContent = words(phase);
  cell("cell-phase", phase === "mission" ? "ok" : phase === "aborted" ? "bad"
    : ["paused", "stopping"].includes(phase) ? "warn" : "info");
  $("mode").textContent = st && st.mode ? "mode " + st.mode : "mode –";
  $("slot").textContent = st && st.slot_number != null ? st.slot_number + " / " + (st.n_slots ?? "?") : "–";
  $("time").textContent = "t " + u(st && st.t_s, 1, "s");
  const link = (st && st.link) || {};
  // the stream matters while the vehicle is in our mode (not in the autopilot's RTL or LAND)
  const active = ACTIVE.has(phase) && !(st && st.ended) && st && ["OFFBOARD", "GUIDED"].includes(st.mode);
  const hb = link.heartbeat_age_s;
  $("hb").textContent = u(hb, 1, "s");
  cell("cell-hb", hb == null ? "" : hb >= 3 ? "bad" : hb >= 1.5 ? "warn" : "ok");
  const sp = link.setpoint_rate_hz;
  $("sp").textContent = u(sp, 0, "Hz");
  cell("cell-sp", sp == null || !active ? "" : sp < 5 ? "bad" : sp < 15 ? "warn" : "ok");
  const rej = link.rejected_frames;
  $("rej").textContent = rej == null ? "–" : String(rej);
  cell("cell-rej", rej == null ? "" : rej > 0 ? "warn" : "ok");
  const b = st && st.battery_pct;
  $("batt").textContent = u(b, 0, "%");
  cell("cell-batt", b == null ? "" : b < 20 ? "bad" : b < 30 ? "warn" : "ok");
  $("armed").textContent = st && st.armed != null ? (st.armed ? "armed" : "disarmed") : "–";
  const fs = (st && st.failsafes) || {};
  const names = Object.keys(fs);
  $("fs").textContent = names.length ? names.map((k) => words(k) + " ×" + fs[k]).join(" · ") : "none";
  const lf = st && st.last_failsafe;
  cell("cell-fs", lf && lf.age_s < 10 ? "bad wide" : names.length ? "warn wide" : "ok wide");
  const ev = st && st.events && st.events[0];
  $("lastev").textContent = lf ? "last failsafe: " + words(lf.event) + ", " + u(lf.age_s, 1, "s") + " ago"
    : ev ? "t " + f(ev.t_s, 1) + " s: " + ev.text : "–";
  renderSource(st);
}

function renderSource(st) {
  st = st || S.state;
  const src = (st && st.source) || {};
  let text, cls, detail = src.detail || "";
  const stale = Date.now() - S.lastMsg > 20000;
  if (!S.connected || stale) {
    text = "view server unreachable"; cls = "bad wide";
    detail = "retrying; the page keeps the last data";
  } else if (src.status === "reconnecting") {
    text = "broker down, reconnecting"; cls = "bad wide";
  } else if (!S.live) {
    text = "replay"; cls = "info wide";
    detail = (src.kind === "mqtt" ? "MQTT " : "folder ") + (src.name || "");
  } else {
    text = {live: "live", ended: "flight ended", stalled: "no new data", gone: "folder gone",
            waiting: "waiting", quiet: "connected, quiet", connecting: "connecting", replay: "finished flight"}[src.status]
      || words(src.status);
    cls = src.status === "live" ? "ok wide" : ["stalled", "gone", "quiet"].includes(src.status) ? "warn wide" : "info wide";
    if (!detail) detail = (src.kind === "mqtt" ? "MQTT " : "folder ") + (src.name || "");
  }
  const skipped = src.skipped ? Object.values(src.skipped).reduce((a, b) => a + b, 0) : 0;
  if (skipped) detail += " · " + skipped + " bad records skipped";
  $("src").textContent = text;
  $("srcdetail").textContent = detail;
  cell("cell-src", cls);
}

// ------------------------------------------------------------------ top view
const MAP = {};
function renderMap(st, tView) {
  if (!MAP.plot) {
    MAP.plot = new Plot($("map"), {equal: true, nx: 8, ny: 6, xUnit: "x [m]", yUnit: "y [m]",
                                   margin: {l: 40, r: 12, t: 8, b: 22}});
  }
  const P = MAP.plot, m = S.mission;
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
  const add = (x, y) => {
    if (x == null || y == null || !isFinite(x) || !isFinite(y)) return;
    x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y);
  };
  const fence = m.box_min_m && m.box_max_m;
  if (S.zoomFence && fence) { add(m.box_min_m[0], m.box_min_m[1]); add(m.box_max_m[0], m.box_max_m[1]); }
  else {
    if (S.box) { add(S.box[0], S.box[2]); add(S.box[1], S.box[3]); }
    if (m.home_m) add(m.home_m[0], m.home_m[1]);
    for (const us of (st && st.users) || []) if (us.position_m) add(us.position_m[0], us.position_m[1]);
    for (const p of ((st && st.plan_m) || []).slice(0, 6)) add(p[0], p[1]);  // the next 5 s (the rest is clipped)
    if (st && st.position_m) add(st.position_m[0], st.position_m[1]);
  }
  if (!isFinite(x0)) { x0 = -20; x1 = 20; y0 = -20; y1 = 20; }
  const span = Math.max(x1 - x0, y1 - y0, 20) * 1.15, cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  P.setDomain(cx - span / 2, cx + span / 2, cy - span / 2, cy + span / 2);
  const d = P.domain;
  // geofence (the mission box), and where it lies outside the view
  const gF = P.layer("fence");
  while (gF.firstChild) gF.removeChild(gF.firstChild);
  if (fence) {
    const bx0 = Math.max(m.box_min_m[0], d[0]), bx1 = Math.min(m.box_max_m[0], d[1]);
    const by0 = Math.max(m.box_min_m[1], d[2]), by1 = Math.min(m.box_max_m[1], d[3]);
    const edges = [[m.box_min_m[0], by0, m.box_min_m[0], by1], [m.box_max_m[0], by0, m.box_max_m[0], by1],
                   [bx0, m.box_min_m[1], bx1, m.box_min_m[1]], [bx0, m.box_max_m[1], bx1, m.box_max_m[1]]];
    for (const e of edges) {
      if (e[0] < d[0] || e[0] > d[1] || e[1] < d[2] || e[1] > d[3] || e[2] < d[0] || e[2] > d[1]) continue;
      svgEl("line", {x1: P.X(e[0]), y1: P.Y(e[1]), x2: P.X(e[2]), y2: P.Y(e[3]), class: "fence"}, gF);
    }
    const out = [];
    if (m.box_max_m[0] > d[1]) out.push("x ≤ " + f(m.box_max_m[0], 0));
    if (m.box_min_m[0] < d[0]) out.push("x ≥ " + f(m.box_min_m[0], 0));
    if (m.box_max_m[1] > d[3]) out.push("y ≤ " + f(m.box_max_m[1], 0));
    if (m.box_min_m[1] < d[2]) out.push("y ≥ " + f(m.box_min_m[1], 0));
    if (out.length) {
      const t = svgEl("text", {x: P.x0 + P.w - 6, y: P.y0 + 14, class: "fence-label", "text-anchor": "end"}, gF);
      t.textContent = "geofence beyond the view: " + out.join(", ") + " m";
    }
  }
  // home
  const gH = P.layer("home");
  if (m.home_m) {
    if (!gH.firstChild) {
      svgEl("rect", {width: 12, height: 12, class: "home"}, gH);
      svgEl("text", {class: "home-label"}, gH).textContent = "H";
    }
    setAttrs(gH.childNodes[0], {x: P.X(m.home_m[0]) - 6, y: P.Y(m.home_m[1]) - 6});
    setAttrs(gH.childNodes[1], {x: P.X(m.home_m[0]) + 9, y: P.Y(m.home_m[1]) + 4});
  }
  // flown track up to the time shown, and the plan ahead
  const k = lastAtOrBefore(S.track, tView, (e) => e[0]);
  P.path("track", "track").setAttribute("d", P.pathData(S.track.slice(0, k + 1).map((e) => [e[1], e[2]])));
  const plan = (st && st.plan_m) || [];
  const pv = st && st.position_m ? [[st.position_m[0], st.position_m[1]]] : [];
  P.path("plan", "plan").setAttribute("d", plan.length ? P.pathData(pv.concat(plan.map((p) => [p[0], p[1]]))) : "M0,0");
  // users
  const gU = P.layer("users");
  const users = (st && st.users) || [];
  while (gU.childNodes.length > users.length) gU.removeChild(gU.lastChild);
  while (gU.childNodes.length < users.length) {
    const g = svgEl("g", {}, gU);
    svgEl("circle", {r: 7}, g);
    svgEl("text", {class: "user-label"}, g);
  }
  users.forEach((us, i) => {
    const g = gU.childNodes[i], p = us.position_m;
    g.setAttribute("display", p ? "inline" : "none");
    if (!p) return;
    const cls = us.served == null ? "unknown" : us.served ? "served" : "unserved";
    setAttrs(g.childNodes[0], {cx: P.X(p[0]), cy: P.Y(p[1]), class: "user " + cls});
    // labels around the marker by user (right, left, right above, left below ...): neighbours overlap less
    const side = i % 2 === 0 ? 1 : -1, dy = [4, 4, -10, 18][i % 4];
    setAttrs(g.childNodes[1], {x: P.X(p[0]) + 10 * side, y: P.Y(p[1]) + dy, "text-anchor": side > 0 ? "start" : "end"});
    setText(g.childNodes[1], "U" + (us.user + 1) + " " + f(us.rate_bit_s_hz, 2));
  });
  // the vehicle (moved by animate())
  const gV = P.layer("vehicle");
  if (!gV.firstChild) {
    svgEl("polygon", {points: "0,-11 8,8 0,3 -8,8", class: "vehicle"}, gV);
  }
  if (!MAP.info) MAP.info = svgEl("text", {class: "vehicle-label"}, $("map"));
  setAttrs(MAP.info, {x: P.x0 + 6, y: P.y0 + P.h - 8});
  const pos = st && st.position_m, vel = st && st.velocity_m_s;
  setText(MAP.info, pos ? "vehicle (" + pos.map((c) => f(c, 1)).join(", ") + ") m · " +
    u(vel ? Math.hypot(vel[0], vel[1], vel[2]) : null, 1, "m/s") : "vehicle: no position yet");
}

function animate(now) {
  const p = vehAt(now);
  const st = S.state;
  if (MAP.plot) {
    const gV = MAP.plot.layer("vehicle");
    if (p && gV.firstChild) {
      const v = st && st.velocity_m_s;
      const speed = v ? Math.hypot(v[0], v[1]) : 0;
      const hdg = speed > 0.3 ? Math.atan2(v[0], v[1]) * 180 / Math.PI : 0;  // from north, clockwise
      gV.firstChild.setAttribute("transform", "translate(" + MAP.plot.X(p[0]).toFixed(1) + "," +
        MAP.plot.Y(p[1]).toFixed(1) + ") rotate(" + hdg.toFixed(0) + ")");
    }
  }
  if (ALT.plot && p && st) {
    const dot = ALT.plot.layer("now");
    if (!dot.firstChild) svgEl("circle", {r: 4, class: "vehicle"}, dot);
    setAttrs(dot.firstChild, {cx: ALT.plot.X(st.t_s), cy: ALT.plot.Y(p[2])});
  }
}

// ------------------------------------------------------------------ altitude
const ALT = {};
function renderAlt(st, tView) {
  if (!ALT.plot) ALT.plot = new Plot($("alt"), {nx: 8, ny: 4, xUnit: "t [s]", yUnit: "z [m]"});
  const P = ALT.plot, m = S.mission;
  const plan = (st && st.plan_m) || [];
  const slot = m.slot_s || 1;
  const planEnd = plan.length && st.plan_t0_s != null ? st.plan_t0_s + (plan.length - 1) * slot : -Infinity;
  const t0 = S.tFirst != null ? S.tFirst : 0;
  const t1 = Math.max(S.tLast != null ? S.tLast : t0 + 10, planEnd, tView || 0, t0 + 10);
  let zTop = m.box_max_m ? m.box_max_m[2] : 0;
  for (const p of S.track) if (p[3] > zTop) zTop = p[3];
  P.setDomain(t0, t1, 0, Math.max(10, zTop * 1.08));
  const g = P.layer("fence");
  while (g.firstChild) g.removeChild(g.firstChild);
  if (m.box_min_m && m.box_max_m) {
    for (const [z, name] of [[m.box_min_m[2], "floor"], [m.box_max_m[2], "ceiling"]]) {
      svgEl("line", {x1: P.x0, x2: P.x0 + P.w, y1: P.Y(z), y2: P.Y(z), class: "fence"}, g);
      svgEl("text", {x: P.x0 + P.w - 4, y: P.Y(z) - 4, class: "fence-label", "text-anchor": "end"}, g)
        .textContent = "geofence " + name + " " + f(z, 0) + " m";
    }
  }
  const k = lastAtOrBefore(S.track, tView, (e) => e[0]);
  P.path("track", "track").setAttribute("d", P.pathData(S.track.slice(0, k + 1).map((e) => [e[0], e[3]])));
  P.path("plan", "plan").setAttribute("d", plan.length
    ? P.pathData(plan.map((p, i) => [st.plan_t0_s + i * slot, p[2]])) : "M0,0");
  const c = P.path("cursor", "cursor");
  c.setAttribute("d", tView != null ? "M" + P.X(tView).toFixed(1) + "," + P.y0 + "V" + (P.y0 + P.h) : "M0,0");
}

// ------------------------------------------------------------------ users
function renderUsers(st) {
  const box = $("users");
  const users = (st && st.users) || [];
  if (!users.length) {
    if (!box.querySelector(".none")) { box.textContent = ""; const p = document.createElement("p"); p.className = "none"; p.textContent = "no slot yet"; box.appendChild(p); }
    return;
  }
  if (box.querySelector(".none")) box.textContent = "";
  const rmin = users[0].r_min_bit_s_hz;
  let top = rmin != null ? 2 * rmin : 1;
  for (const us of users) if (us.rate_bit_s_hz != null) top = Math.max(top, us.rate_bit_s_hz * 1.1);
  let rows = box.querySelectorAll(".urow");
  while (rows.length > users.length) { rows[rows.length - 1].remove(); rows = box.querySelectorAll(".urow"); }
  while (box.querySelectorAll(".urow").length < users.length) {
    const r = document.createElement("div");
    r.className = "urow";
    for (const c of ["name", "bar", "rate", "verdict"]) { const d = document.createElement("div"); d.className = c; r.appendChild(d); }
    const fill = document.createElement("div"); fill.className = "fill"; r.childNodes[1].appendChild(fill);
    const mk = document.createElement("div"); mk.className = "rmin"; mk.title = "R_min"; r.childNodes[1].appendChild(mk);
    const sum = box.querySelector(".summary");
    box.insertBefore(r, sum);
  }
  rows = box.querySelectorAll(".urow");
  let served = 0;
  users.forEach((us, i) => {
    const r = rows[i];
    const cls = us.served == null ? "" : us.served ? "served" : "unserved";
    if (us.served) served += 1;
    r.className = "urow " + cls;
    r.dataset.user = String(us.user);
    r.dataset.rate = us.rate_bit_s_hz == null ? "" : String(us.rate_bit_s_hz);
    r.dataset.served = String(us.served);
    setText(r.childNodes[0], "User " + (us.user + 1));
    r.childNodes[0].style.setProperty("--chip", USER_COLOURS[us.user % USER_COLOURS.length]);
    r.childNodes[1].firstChild.style.width = (us.rate_bit_s_hz == null ? 0 : Math.min(100, 100 * us.rate_bit_s_hz / top)).toFixed(1) + "%";
    r.childNodes[1].childNodes[1].style.left = (rmin == null ? -10 : 100 * rmin / top).toFixed(1) + "%";
    setText(r.childNodes[2], u(us.rate_bit_s_hz, 3, "bit/s/Hz"));
    setText(r.childNodes[3], us.served == null ? "–" : st.ended ? (us.served ? "was served" : "was not served")
      : us.served ? "served" : "not served");
  });
  let sum = box.querySelector(".summary");
  if (!sum) { sum = document.createElement("div"); sum.className = "summary"; box.appendChild(sum); }
  // after the flight the LEDs are off: the rates are those of the last slot, said so
  const last = st.ended ? "the flight is over, its last slot" + (st.slot_number != null ? " (" + st.slot_number + ")" : "") + ": " : "";
  setText(sum, last + "R_min " + u(rmin, 2, "bit/s/Hz") + " (the white tick) · " + served + " of " + users.length +
    " served · sum rate " + u(st.sum_rate_bit_s_hz, 3, "bit/s/Hz") + " · feasible " +
    (st.feasible == null ? "–" : st.feasible ? "yes" : "no") + " · allocator " + (st.allocator || "–") +
    (st.fallback ? " (fallback: " + st.fallback + ")" : ""));
}

// rates of every user over the slots, R_min dashed
const RATES = {};
function renderRates(st) {
  if (!RATES.plot) RATES.plot = new Plot($("rates"), {nx: 10, ny: 3, xUnit: "slot", margin: {l: 40, r: 10, t: 6, b: 22}});
  const P = RATES.plot, m = S.mission;
  const cur = st && st.slot != null ? st.slot : -1;
  const rows = S.slots.filter((s) => s.slot <= cur && s.rates_bit_s_hz);
  let hi = (m.r_min_bit_s_hz || 0.5) * 1.5;
  for (const s of S.slots) for (const r of s.rates_bit_s_hz || []) if (r != null) hi = Math.max(hi, r);
  P.setDomain(0.5, Math.max(m.n_slots || 0, cur + 1, 1) + 0.5, 0, hi * 1.08);
  const k = m.n_users || (rows.length ? rows[0].rates_bit_s_hz.length : 0);
  for (let j = 0; j < k; j++) {
    const path = P.path("u" + j, "rate-user");
    path.setAttribute("stroke", USER_COLOURS[j % USER_COLOURS.length]);
    path.setAttribute("stroke-width", "1.6");
    path.setAttribute("d", P.pathData(rows.map((s) => [s.slot + 1, s.rates_bit_s_hz[j]])));
  }
  const rm = P.path("rmin", "rmin-line");
  rm.setAttribute("d", m.r_min_bit_s_hz != null ? "M" + P.x0 + "," + P.Y(m.r_min_bit_s_hz).toFixed(1) + "H" + (P.x0 + P.w) : "M0,0");
}

// ------------------------------------------------------------------ LEDs
function renderLeds(st) {
  const svg = $("leds");
  const leds = (st && st.leds) || [];
  const r = svg.getBoundingClientRect();
  const key = leds.length + ":" + r.width.toFixed(0) + "x" + r.height.toFixed(0);
  if (svg.dataset.key !== key) {
    while (svg.firstChild) svg.removeChild(svg.firstChild);
    svg.dataset.key = key;
    const n = leds.length, cx = r.width / 2, cy = r.height / 2;
    const ring = n > 1 ? Math.min(r.width, r.height) / 2 - 30 : 0;
    const rad = Math.max(8, Math.min(26, n > 1 ? ring * Math.sin(Math.PI / Math.max(3, n - 1)) * 0.75 : 26));
    for (let j = 0; j < n; j++) {
      const az = j === 0 ? 0 : 2 * Math.PI * (j - 1) / (n - 1);  // from east towards north
      const x = j === 0 ? cx : cx + ring * Math.cos(az), y = j === 0 ? cy : cy - ring * Math.sin(az);
      const g = svgEl("g", {"data-led": j}, svg);
      svgEl("circle", {cx: x, cy: y, r: rad + 5, class: "swing", transform: "rotate(-90 " + x + " " + y + ")"}, g);
      svgEl("circle", {cx: x, cy: y, r: rad, class: "led-off"}, g);
      svgEl("text", {x: x, y: y + 4, "text-anchor": "middle", class: "led-num off"}, g).textContent = String(j);
    }
    if (n > 1) {
      svgEl("text", {x: r.width - 6, y: cy + 4, "text-anchor": "end", class: "ticklabel"}, svg).textContent = "E";
      svgEl("text", {x: cx, y: 12, "text-anchor": "middle", class: "ticklabel"}, svg).textContent = "N";
    }
  }
  const m = S.mission;
  let on = 0, idc = null, level = null, maxSwing = 0;
  leds.forEach((l, j) => {
    const g = svg.childNodes[j];
    if (!g) return;
    const [sw, body, num] = g.childNodes;
    g.dataset.on = l.on ? "1" : "0";
    body.setAttribute("class", l.on ? "led-on" : "led-off");
    body.setAttribute("fill-opacity", l.on ? (0.45 + 0.55 * Math.min(1, l.level == null ? 1 : l.level)).toFixed(2) : "1");
    num.setAttribute("class", "led-num " + (l.on ? "on" : "off"));
    let frac = 0;
    if (l.on) {
      on += 1; idc = l.i_dc_a; level = l.level;
      if (l.swing_a != null) maxSwing = Math.max(maxSwing, l.swing_a);
      const lo = m.led_i_low_a ?? 0, hi = m.led_i_high_a;
      const peak = hi != null && l.i_dc_a != null ? Math.min(l.i_dc_a - lo, hi - l.i_dc_a) : null;
      frac = peak > 0 && l.swing_a != null ? Math.min(1, l.swing_a / peak) : 0;
    }
    const c = 2 * Math.PI * +sw.getAttribute("r");
    sw.setAttribute("stroke-dasharray", (frac * c).toFixed(1) + " " + c.toFixed(1));
    sw.setAttribute("display", frac > 0 ? "inline" : "none");
  });
  const lt = $("leds-text");
  lt.textContent = leds.length ? on + " of " + leds.length + " glowing" + (on ? " at I_DC " + u(idc, 3, "A") + " (" +
    f(level == null ? null : 100 * level, 0) + " % of nominal)" : st && st.ended ? " (all off: the flight is over)" : "")
    : "–";
  if (on) {
    lt.appendChild(document.createElement("br"));
    lt.appendChild(document.createTextNode("signal swing ≤ " + u(maxSwing, 3, "A") + " (arc: swing / peak bound)"));
  }
}

// ------------------------------------------------------------------ power and EE
const POW = {};
const STRIPS = [["p_prop_w", "propulsion", "W", 1, "series-prop"], ["p_led_w", "LEDs", "W", 2, "series-led"],
                ["p_cir_w", "circuit", "W", 2, "series-cir"], ["ee_bit_j_hz", "EE", "bit/J/Hz", 4, "series-ee"]];
function renderPower(st) {
  const svg = $("power");
  const r = svg.getBoundingClientRect();
  const key = r.width.toFixed(0) + "x" + r.height.toFixed(0);
  if (POW.key !== key) {
    while (svg.firstChild) svg.removeChild(svg.firstChild);
    POW.key = key;
    const h = r.height / STRIPS.length;
    POW.plots = STRIPS.map((s, i) => {
      const sub = svgEl("svg", {x: 0, y: i * h, width: r.width, height: h}, svg);
      const last = i === STRIPS.length - 1;
      const p = new Plot(sub, {nx: 12, ny: 3, margin: {l: 60, r: 200, t: 5, b: last ? 20 : 5},
                               xUnit: last ? "slot" : "", xLabels: last, size: {width: r.width, height: h}});
      p.title = svgEl("text", {x: r.width - 190, y: 18, class: "strip-title"}, sub);
      p.value = svgEl("text", {x: r.width - 190, y: 36, class: "strip-value"}, sub);
      return p;
    });
  }
  const m = S.mission;
  const cur = st && st.slot != null ? st.slot : -1;
  const rows = S.slots.filter((s) => s.slot <= cur);
  const n = Math.max(m.n_slots || 0, cur + 1, 1);
  STRIPS.forEach(([k, name, unit, d, cls], i) => {
    const P = POW.plots[i];
    let lo = Infinity, hi = -Infinity;
    for (const s of S.slots) if (s[k] != null) { lo = Math.min(lo, s[k]); hi = Math.max(hi, s[k]); }
    if (!isFinite(lo)) { lo = 0; hi = 1; }
    const pad = (hi - lo) * 0.15 || Math.abs(hi) * 0.1 || 1;
    P.setDomain(0.5, n + 0.5, lo - pad, hi + pad);
    P.path("s", cls).setAttribute("d", P.pathData(rows.map((s) => [s.slot + 1, s[k]])));
    const c = P.path("cursor", "cursor");
    c.setAttribute("d", cur >= 0 ? "M" + P.X(cur + 1).toFixed(1) + "," + P.y0 + "V" + (P.y0 + P.h) : "M0,0");
    const v = k === "ee_bit_j_hz" ? st && st.ee_bit_j_hz
      : st && st.power_w ? st.power_w[{p_prop_w: "propulsion", p_led_w: "leds", p_cir_w: "circuit"}[k]] : null;
    setText(P.title, name + (k === "p_prop_w" && st && st.power_w && st.power_w.total != null
      ? "  (total " + u(st.power_w.total, 1, "W") + ")" : ""));
    setText(P.value, u(v, d, unit));
    if (k === "ee_bit_j_hz") {  // infeasible slots marked along the bottom
      const g = P.layer("bad");
      while (g.firstChild) g.removeChild(g.firstChild);
      for (const s of rows) if (s.feasible === false) {
        svgEl("rect", {x: P.X(s.slot + 1) - 2, y: P.y0 + P.h - 6, width: 4, height: 6, class: "infeasible"}, g);
      }
    }
  });
}

// ------------------------------------------------------------------ replay controls
function renderReplay() {
  const sl = $("slider");
  const t0 = S.tFirst != null ? S.tFirst : 0, t1 = S.tLast != null ? S.tLast : 0;
  if (+sl.min !== t0) sl.min = String(t0);
  if (+sl.max !== t1) sl.max = String(t1);
  const tv = S.state ? S.state.t_s : t1;
  if (S.live || S.playing) sl.value = String(tv);
  const over = S.state && S.state.ended;
  $("slider-t").textContent = "t " + u(tv, 1, "s") + " of " + u(t1, 1, "s") +
    (!S.live ? " (replay)" : over ? " (flight over)" : " (live)");
  $("live").className = S.live ? "active" : "";
  $("play").textContent = S.playing ? "❚❚ pause" : "▶ play";
}

// ------------------------------------------------------------------ the loop
function render() {
  const st = S.state;
  const tView = st && st.t_s != null ? st.t_s : S.tLast;
  renderBanner(st);
  renderMap(st, tView);
  renderAlt(st, tView);
  renderUsers(st);
  renderRates(st);
  renderLeds(st);
  renderPower(st);
  renderReplay();
}

function frame(now) {
  if (S.playing) {
    const speed = +$("speed").value;
    const t = S.playT + (now - S.playWall) / 1000 * speed;
    if (S.tLast != null && t >= S.tLast) {
      S.playing = false;
      requestState(S.tLast);
    } else if (now - S.lastFetch >= 200) {
      requestState(t);
    }
    S.dirty = true;
  }
  if (S.dirty) { S.dirty = false; render(); }
  animate(now);
  requestAnimationFrame(frame);
}

function init() {
  $("slider").addEventListener("input", () => {
    S.live = false; S.playing = false;
    requestState(+$("slider").value);
    S.dirty = true;
  });
  $("live").addEventListener("click", () => {
    S.live = true; S.playing = false;
    if (S.latest) show(S.latest);
    S.dirty = true;
  });
  $("play").addEventListener("click", () => {
    if (S.playing) { S.playing = false; S.dirty = true; return; }
    let t = +$("slider").value;
    if (S.tLast != null && t >= S.tLast - 0.05) t = S.tFirst || 0;  // at the end: from the start
    S.live = false; S.playing = true; S.playT = t; S.playWall = performance.now();
    S.dirty = true;
  });
  $("zoom").addEventListener("click", () => {
    S.zoomFence = !S.zoomFence;
    $("zoom").textContent = S.zoomFence ? "zoom: geofence" : "zoom: flight";
    S.dirty = true;
  });
  window.addEventListener("resize", () => { S.dirty = true; });
  setInterval(() => { S.dirty = true; }, 1000);  // ages and "unreachable" without new data
  connect();
  requestAnimationFrame(frame);
}

document.addEventListener("DOMContentLoaded", init);
