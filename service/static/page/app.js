// The shop-floor page: submit a toolpath as a job, follow it, draw the plan, offer the files.
// Plain JavaScript, no build step, no library; it talks to the /v1 routes of this server.
"use strict";

const $ = (id) => document.getElementById(id);
const SVG_NS = "http://www.w3.org/2000/svg";
const POLL_MS = 500;
const FORMATS = { ngc: "gcode", nc: "gcode", gcode: "gcode", tap: "gcode", cnc: "gcode",
                  dxf: "dxf", json: "json" };
const STATUS_WORDS = {
  ok: "OK: the plan holds the tolerance",
  infeasible: "Infeasible: the tolerance cannot be held",
  time_limit: "Time limit: best plan found in the time allowed",
  solver_failed: "Not runnable: no plan within the axis limits",
};
const STATE_WORDS = { queued: "Queued", running: "Running", succeeded: "Finished",
                      failed: "Failed", cancelled: "Cancelled" };

const state = {
  key: sessionStorage.getItem("contourfeed-api-key") || "",
  jobId: null,
  preview: null,
  points: [],        // flattened kept samples of every segment, arc length over the program
  cursor: -1,        // index into points under the cursor
  view: null,        // path view box {x, y, w, h} in mm (y up)
  fit: null,
  feedRange: [0, 1],
};

// --- HTTP ---------------------------------------------------------------------------------
class ApiError extends Error {}

async function askKey() {
  const dialog = $("key-dialog");
  $("api-key").value = "";
  dialog.showModal();
  await new Promise((resolve) => dialog.addEventListener("close", resolve, { once: true }));
  state.key = $("api-key").value.trim();
  sessionStorage.setItem("contourfeed-api-key", state.key);
}

async function api(path, options = {}, retried = false) {
  const headers = Object.assign({}, options.headers || {});
  if (state.key) headers["X-API-Key"] = state.key;
  let response;
  try {
    response = await fetch(path, Object.assign({}, options, { headers }));
  } catch (err) {
    throw new ApiError(`cannot reach the service (${err.message})`);
  }
  if (response.status === 401 && !retried) {
    await askKey();
    return api(path, options, true);
  }
  if (!response.ok) throw new ApiError(await errorMessage(response));
  return response;
}

// The form's label of a request field pydantic names in a 422 answer.
const FIELD_LABELS = {
  tolerance_mm: "Tolerance (mm)", v_max_mm_s: "Axis velocity max (mm/s)",
  a_max_mm_s2: "Axis acceleration max (mm/s²)", jerk_max_mm_s3: "Axis jerk max (mm/s³)",
  feed_max_mm_s: "Feed max (entered in mm/min, checked in mm/s)", model: "Model",
  toolpath: "Toolpath",
};

function fieldName(loc) {
  // pydantic's location without the plumbing (body, the batch kind, union tags):
  // "items.0.tolerance_mm", prefixed with the form's label of the field when it has one
  const parts = (loc || []).filter((p, i) => p !== "body" &&
    !(i === 1 && ["optimize", "path_info", "predict"].includes(p)) &&
    !/^(function-|tagged-union|json-or)/.test(String(p)));
  const path = parts.join(".");
  const label = FIELD_LABELS[parts[parts.length - 1]];
  return label ? `${label}, ${path}` : path;
}

function located(e) {
  // "file:line: field: message", as the readers' ContourfeedError prints itself
  let where = "";
  if (e.file != null) where = e.file + (e.line != null ? `:${e.line}` : "") + ": ";
  else if (e.line != null) where = `line ${e.line}: `;
  return `${where}${e.field ? e.field + ": " : ""}${e.message}`;
}

async function errorMessage(response) {
  let body = null;
  try { body = await response.json(); } catch (_) { /* not JSON */ }
  if (body && body.error && body.error.message) return located(body.error);
  if (body && typeof body.detail === "string") return body.detail;
  if (body && Array.isArray(body.detail) && body.detail.length) {
    const first = body.detail[0];
    const where = fieldName(first.loc);
    return `${where ? where + ": " : ""}${first.msg}`;
  }
  return `HTTP ${response.status} ${response.statusText}`;
}

// --- formatting -----------------------------------------------------------------------------
const fmtS = (s) => (s == null || !isFinite(s) ? "—" : `${s.toFixed(s < 100 ? 4 : 2)} s`);
const fmtMm = (mm) => (mm == null || !isFinite(mm) ? "—" : `${mm.toFixed(4)} mm`);
const fmtFeed = (mmS) => `${Math.round(mmS * 60).toLocaleString("en-US")} mm/min`;
const fmtLen = (mm) => `${mm.toFixed(mm < 1000 ? 3 : 1)} mm`;

function setNumber(id, value, text) {
  const el = $(id);
  el.textContent = text;
  if (value == null) delete el.dataset.value; else el.dataset.value = String(value);
}

function showError(message) {
  const el = $("error");
  el.textContent = message;
  el.hidden = !message;
}

// --- the form -----------------------------------------------------------------------------
async function loadModels() {
  const select = $("model");
  try {
    const { models } = await (await api("/v1/models")).json();
    select.textContent = "";
    for (const m of models) {
      const opt = document.createElement("option");
      opt.value = m.id;
      opt.textContent = m.id;
      if (m.id === "default") opt.selected = true;
      select.append(opt);
    }
    if (!models.length) select.innerHTML = "<option value=''>(server default)</option>";
  } catch (err) {
    select.innerHTML = "<option value=''>(server default)</option>";
    showError(`Models: ${err.message}`);
  }
}

function numberField(id) {
  const raw = $(id).value.trim();
  if (raw === "") return null;
  const v = Number(raw);
  if (!isFinite(v) || v <= 0) {
    throw new ApiError(`${$(id).labels[0].textContent}: must be a positive number`);
  }
  return v;
}

async function buildRequest() {
  const file = $("toolpath").files[0];
  if (!file) throw new ApiError("Toolpath: choose a file (G-code, DXF or JSON)");
  const ext = (file.name.split(".").pop() || "").toLowerCase();
  const format = FORMATS[ext];
  if (!format) {
    throw new ApiError(`${file.name}: unknown file type .${ext} (G-code .ngc/.nc/.gcode/.tap, ` +
                       "DXF .dxf, JSON .json)");
  }
  const text = await file.text();
  if (!text.trim()) throw new ApiError(`${file.name}: the file is empty`);
  const tolerance = numberField("tolerance");
  if (tolerance == null) throw new ApiError("Tolerance (mm): enter the contour tolerance");
  const item = { toolpath: { format, text, name: file.name }, tolerance_mm: tolerance };
  const model = $("model").value;
  if (model) item.model = model;
  const axis = {};
  const v = numberField("v-max"), a = numberField("a-max"), j = numberField("j-max");
  if (v != null) axis.v_max_mm_s = v;
  if (a != null) axis.a_max_mm_s2 = a;
  if (j != null) axis.jerk_max_mm_s3 = j;
  const feed = numberField("feed-max");
  const limits = {};
  if (Object.keys(axis).length) limits.all = axis;
  if (feed != null) limits.feed_max_mm_s = feed / 60;
  if (Object.keys(limits).length) item.limits = limits;
  return { kind: "optimize", items: [item] };
}

async function submit(event) {
  event.preventDefault();
  showError("");
  const button = $("optimize");
  button.disabled = true;
  try {
    const body = await buildRequest();
    const job = await (await api("/v1/jobs", {
      method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify(body),
    })).json();
    openJob(job.id);
  } catch (err) {
    showError(err.message);
    button.disabled = false;
  }
}

// --- following a job ------------------------------------------------------------------------
function openJob(jobId) {
  state.jobId = jobId;
  const url = new URL(window.location.href);
  url.searchParams.set("job", jobId);
  window.history.replaceState(null, "", url);
  $("job").hidden = false;
  $("job-id").textContent = jobId;
  $("result").hidden = true;
  poll(jobId);
}

async function poll(jobId) {
  const started = Date.now();
  for (;;) {
    if (state.jobId !== jobId) return;
    let job;
    try {
      job = await (await api(`/v1/jobs/${jobId}`)).json();
    } catch (err) {
      showError(err.message);
      $("optimize").disabled = false;
      return;
    }
    showProgress(job, (Date.now() - started) / 1000);
    if (job.state === "succeeded" || job.state === "failed" || job.state === "cancelled") {
      $("optimize").disabled = false;
      return finished(job);
    }
    await new Promise((r) => setTimeout(r, POLL_MS));
  }
}

function showProgress(job, elapsedS) {
  const bar = $("job-progress");
  const words = STATE_WORDS[job.state] || job.state;
  let text = words;
  if (typeof job.progress === "number") {
    bar.value = Math.max(0, Math.min(1, job.progress));
    text += ` ${Math.round(bar.value * 100)} %`;
  } else if (job.state === "running" || job.state === "queued") {
    bar.removeAttribute("value");  // indeterminate
  } else {
    bar.value = 1;
  }
  if (job.state === "running" || job.state === "queued") text += ` (${elapsedS.toFixed(0)} s)`;
  $("job-state").textContent = text;
  $("job-state").dataset.state = job.state;
}

async function finished(job) {
  if (job.state === "cancelled") return showError("The job was cancelled.");
  const item = (job.items || [])[0];
  if (item && item.status === "error") {
    const e = item.error || {};
    return showError(e.message ? located(e) : e.detail || "the item failed");
  }
  if (job.state === "failed") return showError(job.error || "the job failed");
  try {
    const preview = await (await api(`/v1/jobs/${job.id}/preview?item=0`)).json();
    showResult(job.id, preview);
  } catch (err) {
    showError(err.message);
  }
}

// --- the result -----------------------------------------------------------------------------
function showResult(jobId, preview) {
  state.preview = preview;
  const t = preview.totals;
  const status = preview.status;
  const verdict = $("verdict");
  verdict.className = `verdict ${status}`;
  verdict.dataset.status = status;
  verdict.textContent = STATUS_WORDS[status] || status;
  const why = document.createElement("span");
  why.className = "why";
  const segs = preview.segments;
  if (status === "infeasible") {
    const mins = segs.map((s) => s.min_achievable_contour_error_mm).filter((v) => v != null);
    const smallest = mins.length ? Math.max(...mins) : null;
    why.textContent = `Smallest achievable contour error ${fmtMm(smallest)}` +
      ` (tolerance ${fmtMm(preview.tolerance_mm)}): raise the tolerance or change the path.`;
    why.id = "min-achievable";
    if (smallest != null) why.dataset.value = String(smallest);
  } else if (status === "time_limit") {
    why.textContent = "The solver stopped at its time limit; the plan holds the tolerance but may be slower than the best.";
  } else if (status === "solver_failed") {
    why.textContent = "Do not run this plan: " + (segs.find((s) => s.status === "solver_failed") || {}).message;
  } else {
    why.textContent = `Predicted contour error stays under ${fmtMm(preview.tolerance_mm)} everywhere.`;
  }
  verdict.append(why);

  const ratio = (a, b) => (a != null && b ? ` ×${(a / b).toFixed(2)}` : "");
  setNumber("cycle-time", t.cycle_time_s, fmtS(t.cycle_time_s));
  setNumber("kinematic-time", t.kinematic_cycle_time_s, fmtS(t.kinematic_cycle_time_s));
  setNumber("jerk-time", t.jerk_limited_cycle_time_s, fmtS(t.jerk_limited_cycle_time_s));
  const span = document.createElement("span");
  span.className = "ratio";
  span.textContent = t.jerk_limited_cycle_time_s
    ? `(plan ${ratio(t.cycle_time_s, t.jerk_limited_cycle_time_s).trim()})` : "";
  $("jerk-time").append(span);
  setNumber("max-error", t.max_contour_error_mm, fmtMm(t.max_contour_error_mm));
  setNumber("tolerance-out", preview.tolerance_mm, fmtMm(preview.tolerance_mm));
  const margins = segs.map((s) => s.margin_mm).filter((m) => m != null);
  const margin = margins.length ? Math.max(...margins) : null;
  setNumber("margin", margin, fmtMm(margin));
  setNumber("segments", t.n_segments, String(t.n_segments));
  setNumber("override-time", null, "computing…");
  setNumber("saved", null, "—");
  loadOverride(jobId);

  const notes = $("segment-notes");
  notes.textContent = "";
  for (const s of segs) {
    if (s.status === "ok" && !s.message) continue;
    const p = document.createElement("p");
    const line = s.source_line != null ? `, line ${s.source_line}` : "";
    p.textContent = `Segment ${s.index + 1}${line}: ${s.status}${s.message ? ": " + s.message : ""}`;
    notes.append(p);
  }

  const base = `/v1/jobs/${jobId}/result`;
  for (const [id, fmt, ext] of [["dl-gcode", "gcode", "ngc"], ["dl-csv", "csv", "csv"],
                                ["dl-json", "json", "json"]]) {
    const a = $(id);
    a.href = `${base}?format=${fmt}` + (fmt === "json" ? "" : "&item=0");
    a.setAttribute("download", `${jobId.slice(0, 12)}.${ext}`);
    a.dataset.format = fmt;
  }
  $("result").hidden = false;
  flatten(preview);
  drawAll();
}

async function loadOverride(jobId) {
  try {
    const o = await (await api(`/v1/jobs/${jobId}/override?item=0`)).json();
    if (state.jobId !== jobId) return;
    if (o.cycle_time_s == null) {
      setNumber("override-time", null, "none holds");
      const note = document.createElement("p");
      note.textContent = `Feed override: ${o.message}`;
      $("segment-notes").append(note);
      return;
    }
    setNumber("override-time", o.cycle_time_s, fmtS(o.cycle_time_s));
    const span = document.createElement("span");
    span.className = "ratio";
    span.textContent = `(${Math.round(o.factor * 100)} % feed)`;
    $("override-time").append(span);
    $("override-time").dataset.factor = String(o.factor);
    const ours = state.preview.totals.cycle_time_s;
    const saved = o.cycle_time_s - ours;
    setNumber("saved", saved, fmtS(saved));
    const pct = document.createElement("span");
    pct.className = "ratio";
    pct.textContent = `(${(100 * saved / o.cycle_time_s).toFixed(1)} %)`;
    $("saved").append(pct);
  } catch (err) {
    if (state.jobId !== jobId) return;
    setNumber("override-time", null, "not available");
    const note = document.createElement("p");
    note.textContent = `Feed override: ${err.message}`;
    $("segment-notes").append(note);
  }
}

function flatten(preview) {
  const pts = [];
  let offset = 0;
  for (const seg of preview.segments) {
    const p = seg.points;
    const s0 = p.s_mm.length ? p.s_mm[0] : 0;
    for (let k = 0; k < p.s_mm.length; k++) {
      pts.push({ seg: seg.index, s: offset + p.s_mm[k] - s0, x: p.x_mm[k], y: p.y_mm[k],
                 feed: p.feed_mm_s[k], err: p.contour_mm[k], t: p.t_s[k] });
    }
    offset += seg.length_mm;
  }
  state.points = pts;
  state.cursor = -1;
  let fmax = 0;
  for (const p of pts) fmax = Math.max(fmax, p.feed);
  state.feedRange = [0, fmax || 1];
  const xs = pts.map((p) => p.x), ys = pts.map((p) => p.y);
  const x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
  const pad = 0.06 * Math.max(x1 - x0, y1 - y0, 1e-3);
  state.fit = { x: x0 - pad, y: y0 - pad, w: x1 - x0 + 2 * pad, h: y1 - y0 + 2 * pad };
  state.view = Object.assign({}, state.fit);
}

// --- drawing --------------------------------------------------------------------------------
function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (parent) parent.append(node);
  return node;
}

// Viridis at five stops (perceptually ordered, readable by colour-blind eyes), interpolated.
const RAMP = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
function feedColour(f) {
  const [lo, hi] = state.feedRange;
  const u = Math.max(0, Math.min(1, (f - lo) / (hi - lo || 1))) * (RAMP.length - 1);
  const i = Math.min(RAMP.length - 2, Math.floor(u)), w = u - i;
  const c = RAMP[i].map((v, k) => Math.round(v + w * (RAMP[i + 1][k] - v)));
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}

function svgSize(svg) {
  const r = svg.getBoundingClientRect();
  return [Math.max(10, r.width), Math.max(10, r.height)];
}

function drawAll() {
  drawPath();
  drawFeed();
  drawError();
  drawLegend();
  showCursor(state.cursor);
}

function pathTransform(svg) {
  // mm -> screen px, y up, equal scale on both axes, the view box centred
  const [W, H] = svgSize(svg);
  const v = state.view;
  const k = Math.min(W / v.w, H / v.h);
  const cx = v.x + v.w / 2, cy = v.y + v.h / 2;
  return { k, W, H, sx: (x) => W / 2 + (x - cx) * k, sy: (y) => H / 2 - (y - cy) * k,
           ix: (px) => cx + (px - W / 2) / k, iy: (py) => cy - (py - H / 2) / k };
}

function drawPath() {
  const svg = $("path-svg");
  svg.textContent = "";
  $("path-empty").hidden = state.points.length > 0;
  if (!state.points.length) return;
  const T = pathTransform(svg);
  svg.setAttribute("viewBox", `0 0 ${T.W} ${T.H}`);
  drawScaleBar(svg, T);
  const pts = state.points;
  // everything that moves with the view (a drag translates this group, then redraws)
  const root = el("g", { id: "path-root" }, svg);
  const lines = el("g", { "stroke-width": 3, "stroke-linecap": "round" }, root);
  lines.id = "path-lines";
  for (let k = 1; k < pts.length; k++) {
    const a = pts[k - 1], b = pts[k];
    if (a.seg !== b.seg) {
      el("line", { class: "rapid", x1: T.sx(a.x), y1: T.sy(a.y), x2: T.sx(b.x), y2: T.sy(b.y) },
         root);
      continue;
    }
    el("line", { x1: T.sx(a.x).toFixed(1), y1: T.sy(a.y).toFixed(1), x2: T.sx(b.x).toFixed(1),
                 y2: T.sy(b.y).toFixed(1), stroke: feedColour(0.5 * (a.feed + b.feed)) }, lines);
  }
  // the worst predicted contour error over the program: ring, cross and words
  const worst = worstSegment();
  if (worst && worst.worst) {
    const w = worst.worst, X = T.sx(w.x_mm), Y = T.sy(w.y_mm);
    const g = el("g", { id: "worst-marker" }, root);
    el("circle", { class: "worst", cx: X, cy: Y, r: 11 }, g);
    el("line", { class: "worst", x1: X - 17, y1: Y, x2: X - 6, y2: Y }, g);
    el("line", { class: "worst", x1: X + 6, y1: Y, x2: X + 17, y2: Y }, g);
    el("line", { class: "worst", x1: X, y1: Y - 17, x2: X, y2: Y - 6 }, g);
    el("line", { class: "worst", x1: X, y1: Y + 6, x2: X, y2: Y + 17 }, g);
    const right = X < T.W - 230;
    const label = el("text", { class: "worst-label", x: right ? X + 20 : X - 20, y: Y - 14,
                               "text-anchor": right ? "start" : "end" }, g);
    label.textContent = `worst predicted error ${Math.abs(w.contour_mm).toFixed(4)} mm`;
  }
  el("circle", { id: "path-hover", class: "hover-dot", r: 8, cx: -100, cy: -100 }, root);
}

function drawScaleBar(svg, T) {
  // a round length about a fifth of the view's width, bottom left
  const target = T.W / 5 / T.k;
  const p = Math.pow(10, Math.floor(Math.log10(target)));
  const len = [1, 2, 5, 10].map((m) => m * p).filter((L) => L <= target).pop() || p;
  const x0 = 16, y0 = T.H - 14, x1 = x0 + len * T.k;
  const g = el("g", { class: "axis" }, svg);
  el("path", { d: `M${x0},${y0 - 5}V${y0}H${x1}V${y0 - 5}`, fill: "none" }, g);
  const t = el("text", { x: (x0 + x1) / 2, y: y0 - 7, "text-anchor": "middle" }, g);
  t.textContent = `${len >= 1 ? len : len.toPrecision(1)} mm`;
}

function worstSegment() {
  const segs = (state.preview || {}).segments || [];
  let best = null;
  for (const s of segs) {
    if (s.worst && (!best || Math.abs(s.worst.contour_mm) > Math.abs(best.worst.contour_mm))) {
      best = s;
    }
  }
  return best;
}

function niceTicks(lo, hi, n) {
  const span = hi - lo || 1;
  const step0 = span / n;
  const p = Math.pow(10, Math.floor(Math.log10(step0)));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * p).find((s) => s >= step0) || p * 10;
  const ticks = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9 * span; v += step) ticks.push(v);
  return { ticks, step };
}

function chartFrame(svg, yMax, yLabelFmt) {
  const [W, H] = svgSize(svg);
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.textContent = "";
  const m = { l: 64, r: 14, t: 8, b: 22 };
  const pts = state.points;
  const sMax = pts.length ? pts[pts.length - 1].s : 1;
  const X = (s) => m.l + (s / (sMax || 1)) * (W - m.l - m.r);
  const Y = (v) => H - m.b - (v / (yMax || 1)) * (H - m.t - m.b);
  const grid = el("g", { class: "grid" }, svg);
  const axis = el("g", { class: "axis" }, svg);
  for (const v of niceTicks(0, yMax, 4).ticks) {
    el("line", { x1: m.l, x2: W - m.r, y1: Y(v), y2: Y(v) }, grid);
    const t = el("text", { x: m.l - 6, y: Y(v) + 4, "text-anchor": "end" }, axis);
    t.textContent = yLabelFmt(v);
  }
  const { ticks } = niceTicks(0, sMax, 8);
  for (const s of ticks) {
    el("line", { x1: X(s), x2: X(s), y1: H - m.b, y2: H - m.b + 4 }, axis);
    const t = el("text", { x: X(s), y: H - 6, "text-anchor": "middle" }, axis);
    t.textContent = `${+s.toPrecision(6)}`;
  }
  el("path", { d: `M${m.l},${m.t}V${H - m.b}H${W - m.r}`, fill: "none" }, axis);
  return { X, Y, W, H, m, sMax };
}

function polyline(svg, pts, X, Y, value, cls, attrs = {}) {
  // one polyline per segment (rapids between segments are not drawn)
  let d = "";
  let seg = null;
  for (const p of pts) {
    d += `${p.seg === seg ? "L" : "M"}${X(p.s).toFixed(1)},${Y(value(p)).toFixed(1)}`;
    seg = p.seg;
  }
  return el("path", Object.assign({ class: cls, d }, attrs), svg);
}

function drawFeed() {
  const svg = $("feed-svg");
  const fmax = state.feedRange[1] * 60;
  const F = chartFrame(svg, fmax * 1.05, (v) => v.toLocaleString("en-US"));
  if (!state.points.length) return;
  polyline(svg, state.points, F.X, F.Y, (p) => p.feed * 60, "series", { id: "feed-line" });
  el("line", { id: "feed-cursor", class: "cursor", x1: -10, x2: -10, y1: F.m.t, y2: F.H - F.m.b },
     svg);
  state.feedFrame = F;
}

function drawError() {
  const svg = $("error-svg");
  const tol = (state.preview || {}).tolerance_mm || 0;
  const margins = ((state.preview || {}).segments || []).map((s) => s.margin_mm || 0);
  const margin = margins.length ? Math.max(...margins) : 0;
  let emax = 0;
  for (const p of state.points) emax = Math.max(emax, Math.abs(p.err));
  const top = Math.max(emax, tol) * 1.12 || 1;
  const F = chartFrame(svg, top, (v) => v.toFixed(top < 0.01 ? 4 : 3));
  if (!state.points.length) return;
  el("line", { class: "tol", x1: F.m.l, x2: F.W - F.m.r, y1: F.Y(tol), y2: F.Y(tol) }, svg);
  const legend = $("error-legend");
  const sample = (cls) => `<svg width="26" height="10" aria-hidden="true"><line class="${cls}" ` +
    `x1="0" y1="5" x2="26" y2="5"/></svg>`;
  legend.innerHTML = `<span class="key">${sample("series")} predicted</span>` +
    `<span class="key">${sample("tol")} tolerance ${tol.toFixed(4)} mm</span>`;
  if (margin > 0 && tol - margin > 0) {
    const planned = tol - margin;
    el("line", { class: "planned", x1: F.m.l, x2: F.W - F.m.r, y1: F.Y(planned),
                 y2: F.Y(planned) }, svg);
    legend.innerHTML += `<span class="key">${sample("planned")} planned limit ` +
      `${planned.toFixed(4)} mm (tolerance − margin)</span>`;
  }
  polyline(svg, state.points, F.X, F.Y, (p) => Math.abs(p.err), "series", { id: "error-line" });
  el("line", { id: "error-cursor", class: "cursor", x1: -10, x2: -10, y1: F.m.t,
               y2: F.H - F.m.b }, svg);
  state.errorFrame = F;
}

function drawLegend() {
  const box = $("feed-legend");
  box.textContent = "";
  if (!state.points.length) return;
  const [lo, hi] = state.feedRange;
  const ramp = document.createElement("span");
  ramp.className = "ramp";
  ramp.style.background = `linear-gradient(to right, ${RAMP.map((c) => `rgb(${c})`).join(",")})`;
  const a = document.createElement("span");
  a.textContent = fmtFeed(lo);
  const b = document.createElement("span");
  b.textContent = fmtFeed(hi);
  const key = document.createElement("span");
  key.className = "key";
  key.innerHTML = "<svg width='22' height='14' aria-hidden='true'><line x1='0' y1='7' x2='22' " +
    "y2='7' stroke='#8b96a1' stroke-dasharray='4 4'/></svg> rapid (not timed)";
  const worst = document.createElement("span");
  worst.className = "key";
  worst.innerHTML = "<svg width='18' height='18' aria-hidden='true'><circle cx='9' cy='9' r='6' " +
    "fill='none' stroke='#a3161b' stroke-width='2.5'/></svg> worst predicted error";
  box.append("feed", a, ramp, b, key, worst);
}

// --- cursor: hover and keys -----------------------------------------------------------------
function showCursor(k) {
  state.cursor = k;
  const pts = state.points;
  const dot = $("path-hover");
  if (k < 0 || k >= pts.length) {
    if (dot) { dot.setAttribute("cx", -100); dot.setAttribute("cy", -100); }
    return;
  }
  const p = pts[k];
  const T = pathTransform($("path-svg"));
  if (dot) { dot.setAttribute("cx", T.sx(p.x)); dot.setAttribute("cy", T.sy(p.y)); }
  for (const [id, F] of [["feed-cursor", state.feedFrame], ["error-cursor", state.errorFrame]]) {
    const line = $(id);
    if (line && F) { line.setAttribute("x1", F.X(p.s)); line.setAttribute("x2", F.X(p.s)); }
  }
  const tol = state.preview.tolerance_mm;
  const readout = $("readout");
  const nSeg = state.preview.segments.length;
  readout.textContent = `Arc length ${fmtLen(p.s)} · feed ${fmtFeed(p.feed)} · predicted error ` +
    `${Math.abs(p.err).toFixed(4)} mm (${Math.round(100 * Math.abs(p.err) / tol)} % of ` +
    `tolerance) · X ${p.x.toFixed(3)} Y ${p.y.toFixed(3)} · segment ${p.seg + 1} of ${nSeg}`;
  Object.assign(readout.dataset, { s: p.s, feed: p.feed, err: p.err });
}

function nearestByS(s) {
  const pts = state.points;
  let lo = 0, hi = pts.length - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (pts[mid].s < s) lo = mid; else hi = mid;
  }
  return Math.abs(pts[lo].s - s) <= Math.abs(pts[hi].s - s) ? lo : hi;
}

function chartHover(svg, frameKey) {
  svg.addEventListener("mousemove", (ev) => {
    const F = state[frameKey];
    if (!F || !state.points.length) return;
    const r = svg.getBoundingClientRect();
    const s = ((ev.clientX - r.left - F.m.l) / (F.W - F.m.l - F.m.r)) * F.sMax;
    showCursor(nearestByS(Math.max(0, Math.min(F.sMax, s))));
  });
  svg.addEventListener("keydown", (ev) => stepCursor(ev));
}

function stepCursor(ev) {
  if (!state.points.length) return;
  const n = state.points.length;
  const big = Math.max(1, Math.round(n / 50));
  const step = { ArrowRight: 1, ArrowLeft: -1, PageDown: big, PageUp: -big }[ev.key];
  if (ev.key === "Home") showCursor(0);
  else if (ev.key === "End") showCursor(n - 1);
  else if (step) showCursor(Math.max(0, Math.min(n - 1, (state.cursor < 0 ? 0 : state.cursor) +
                                                     step * (ev.shiftKey ? 10 : 1))));
  else return;
  ev.preventDefault();
}

function pathEvents() {
  const svg = $("path-svg");
  let drag = null;
  svg.addEventListener("mousemove", (ev) => {
    if (!state.points.length) return;
    const T = pathTransform(svg);
    const r = svg.getBoundingClientRect();
    if (drag) {
      drag.dx = ev.clientX - drag.x;
      drag.dy = ev.clientY - drag.y;
      $("path-root").setAttribute("transform", `translate(${drag.dx},${drag.dy})`);
      return;
    }
    const mx = ev.clientX - r.left, my = ev.clientY - r.top;
    let best = -1, bestD = 400;  // within 20 px
    state.points.forEach((p, k) => {
      const d = (T.sx(p.x) - mx) ** 2 + (T.sy(p.y) - my) ** 2;
      if (d < bestD) { bestD = d; best = k; }
    });
    if (best >= 0) showCursor(best);
  });
  svg.addEventListener("mousedown", (ev) => {
    if (!state.points.length || ev.button !== 0) return;
    drag = { x: ev.clientX, y: ev.clientY, dx: 0, dy: 0 };
    svg.classList.add("dragging");
  });
  window.addEventListener("mouseup", () => {
    if (!drag) return;
    const k = pathTransform(svg).k;
    state.view.x -= drag.dx / k;
    state.view.y += drag.dy / k;
    drag = null;
    svg.classList.remove("dragging");
    drawPath();
    showCursor(state.cursor);
  });
  svg.addEventListener("wheel", (ev) => {
    if (!state.points.length) return;
    ev.preventDefault();
    const T = pathTransform(svg);
    const r = svg.getBoundingClientRect();
    zoom(ev.deltaY < 0 ? 1.25 : 0.8, T.ix(ev.clientX - r.left), T.iy(ev.clientY - r.top));
  }, { passive: false });
  svg.addEventListener("keydown", (ev) => {
    if (!state.points.length) return;
    const v = state.view, d = 0.1;
    const moves = { ArrowLeft: [-d, 0], ArrowRight: [d, 0], ArrowUp: [0, d], ArrowDown: [0, -d] };
    if (moves[ev.key]) {
      v.x += moves[ev.key][0] * v.w;
      v.y += moves[ev.key][1] * v.h;
      drawPath();
      showCursor(state.cursor);
    } else if (ev.key === "+" || ev.key === "=") zoom(1.25);
    else if (ev.key === "-") zoom(0.8);
    else if (ev.key === "0") resetView();
    else return;
    ev.preventDefault();
  });
  $("zoom-in").addEventListener("click", () => zoom(1.25));
  $("zoom-out").addEventListener("click", () => zoom(0.8));
  $("zoom-reset").addEventListener("click", resetView);
}

function zoom(factor, cx = null, cy = null) {
  if (!state.view) return;
  const v = state.view;
  const px = cx == null ? v.x + v.w / 2 : cx, py = cy == null ? v.y + v.h / 2 : cy;
  const w = v.w / factor, h = v.h / factor;
  state.view = { x: px - (px - v.x) / factor, y: py - (py - v.y) / factor, w, h };
  drawPath();
  showCursor(state.cursor);
}

function resetView() {
  if (!state.fit) return;
  state.view = Object.assign({}, state.fit);
  drawPath();
  showCursor(state.cursor);
}

// --- downloads and the twin (fetched, so that they carry the API key) ------------------------
async function download(ev) {
  if (!state.key) return;  // a plain link does it
  ev.preventDefault();
  const a = ev.currentTarget;
  try {
    const blob = await (await api(a.getAttribute("href"))).blob();
    const url = URL.createObjectURL(blob);
    const tmp = document.createElement("a");
    tmp.href = url;
    tmp.download = a.getAttribute("download");
    document.body.append(tmp);
    tmp.click();
    tmp.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
  } catch (err) {
    showError(err.message);
  }
}

async function twinCheck() {
  const dialog = $("twin-dialog");
  const img = $("twin-img");
  img.removeAttribute("src");
  $("twin-state").textContent = "Running the plan on the twin…";
  dialog.showModal();
  try {
    const blob = await (await api(`/v1/jobs/${state.jobId}/result?format=png&item=0`)).blob();
    img.src = URL.createObjectURL(blob);
    $("twin-state").textContent = "";
  } catch (err) {
    $("twin-state").textContent = err.message;
  }
}

// --- start ----------------------------------------------------------------------------------
function start() {
  $("job-form").addEventListener("submit", submit);
  $("toolpath").addEventListener("change", () => showError(""));
  pathEvents();
  chartHover($("feed-svg"), "feedFrame");
  chartHover($("error-svg"), "errorFrame");
  for (const id of ["dl-gcode", "dl-csv", "dl-json"]) $(id).addEventListener("click", download);
  $("twin-check").addEventListener("click", twinCheck);
  $("twin-close").addEventListener("click", () => $("twin-dialog").close());
  // redraw when a drawing's box changes (window size, a legend wrapping to two lines)
  let resizing = null;
  const sizes = new Map();
  const observer = new ResizeObserver((entries) => {
    let changed = false;
    for (const e of entries) {
      const key = `${Math.round(e.contentRect.width)}x${Math.round(e.contentRect.height)}`;
      if (sizes.get(e.target) !== key) { sizes.set(e.target, key); changed = true; }
    }
    if (!changed) return;
    clearTimeout(resizing);
    resizing = setTimeout(drawAll, 60);
  });
  for (const id of ["path-svg", "feed-svg", "error-svg"]) observer.observe($(id));
  drawAll();
  loadModels().then(() => {
    const jobId = new URL(window.location.href).searchParams.get("job");
    if (jobId && /^[0-9a-f]{8,64}$/.test(jobId)) openJob(jobId);
  });
}

document.addEventListener("DOMContentLoaded", start);
