// P3-PO annotate page: click K points on one frame; the server validates and writes them.
// Coordinates are ORIGINAL image pixels in the OpenCV convention: the centre of pixel (i, j) is
// exactly (i, j), so the overlay's viewBox runs from -0.5 to W-0.5 and a click maps linearly.
// Each point lies on an object (an integer id, one colour each); a new point joins the previous
// point's object unless "New object" (N) is armed.
// Several cameras: each point belongs to the camera it was clicked on (state.cams, an index into
// CAMS); the camera menu (or C) switches the image, and only that camera's points are drawn and hit.
"use strict";

const PALETTE = ["#ff5a5f", "#4cd487", "#4c8dff", "#ffc53d", "#c77dff",
                 "#2ed3d3", "#ff8c42", "#f06bd0", "#a3e048", "#b0b7c3"];
const HIT_PX = 7;      // screen pixels: a press this close to a point grabs it
const DRAG_PX = 3;     // screen pixels of motion before a press becomes a drag
const SVG_NS = "http://www.w3.org/2000/svg";

const $ = (id) => document.getElementById(id);
const img = $("frame"), svg = $("overlay"), list = $("points"), statusEl = $("status");

const state = { points: [], labels: [], objects: [], cams: [], selected: -1 };
let CAMS = [], view = 0;  // the cameras offered ({camera, width, height}) and the one shown
const history = [];
let W = 0, H = 0, zoom = null, scale = 1, drag = null, done = false, labelEdit = null, showLabels = true;
let newObject = false;  // armed: the next click starts a new object

// ---- state and undo --------------------------------------------------------------------------
const snapshot = () => ({ points: state.points.map((p) => p.slice()), labels: state.labels.slice(),
                          objects: state.objects.slice(), cams: state.cams.slice(), selected: state.selected });
function pushHistory(snap) {
  history.push(snap || snapshot());
  if (history.length > 1000) history.shift();
}
function undo() {
  if (!history.length || done) return;
  Object.assign(state, history.pop());
  if (state.selected >= 0 && state.cams[state.selected] !== view) showCamera(state.cams[state.selected]);
  setStatus("");
  render();
}
function nextLabel() {
  const used = new Set(state.labels);
  let i = 0;
  while (used.has("p" + i)) i++;
  return "p" + i;
}
const objectIds = () => [...new Set(state.objects)].sort((a, b) => a - b);
const freshObject = () => (state.objects.length ? Math.max(...state.objects) + 1 : 0);
const colourOf = (i) => PALETTE[state.objects[i] % PALETTE.length];
const onView = (i) => state.cams[i] === view;
function addPoint(x, y) {
  pushHistory();
  // A point joins the previous point's object on this camera; the first on a camera starts one
  // (each camera's points are tracked on its own stream).
  const mine = state.points.map((_, i) => i).filter(onView);
  const previous = mine.length ? state.objects[mine.at(-1)] : null;
  state.points.push([x, y]);
  state.labels.push(nextLabel());
  state.objects.push(newObject || previous === null ? (state.points.length > 1 ? freshObject() : 0) : previous);
  state.cams.push(view);
  newObject = false;
  state.selected = state.points.length - 1;
  render();
  return state.selected;
}
function removePoint(i) {
  if (i < 0 || i >= state.points.length || done) return;
  pushHistory();
  state.points.splice(i, 1);
  state.labels.splice(i, 1);
  state.objects.splice(i, 1);
  state.cams.splice(i, 1);
  state.selected = state.points.length ? Math.min(i, state.points.length - 1) : -1;
  render();
}
function setObject(i, id) {
  if (done || state.objects[i] === id) return;
  pushHistory();
  state.objects[i] = id;
  setStatus("");
  render();
}
function toggleNewObject() {
  if (done) return;
  newObject = !newObject;
  render();
}
const clampX = (x) => Math.min(Math.max(x, 0), W - 1);
const clampY = (y) => Math.min(Math.max(y, 0), H - 1);

// ---- coordinates -------------------------------------------------------------------------------
function toImage(e) {  // screen -> image pixel coordinates (sub-pixel)
  const r = img.getBoundingClientRect();
  return [(e.clientX - r.left) * W / r.width - 0.5, (e.clientY - r.top) * H / r.height - 0.5];
}
function hitTest(e) {  // index of the point nearest the pointer within HIT_PX, or -1
  const r = img.getBoundingClientRect(), s = r.width / W;
  let best = -1, bestD = HIT_PX;
  state.points.forEach(([x, y], i) => {
    if (!onView(i)) return;
    const d = Math.hypot(r.left + (x + 0.5) * s - e.clientX, r.top + (y + 0.5) * s - e.clientY);
    if (d <= bestD) { best = i; bestD = d; }
  });
  return best;
}

// ---- drawing ---------------------------------------------------------------------------------
function el(tag, attrs, parent) {
  const node = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (parent) parent.appendChild(node);
  return node;
}
function renderOverlay() {
  svg.replaceChildren();
  const k = 1 / scale;  // image pixels per screen pixel
  state.points.forEach(([x, y], i) => {
    if (!onView(i)) return;
    const colour = colourOf(i), sel = i === state.selected;
    const g = el("g", { class: "mark" + (sel ? " selected" : ""), "data-i": i }, svg);
    if (sel) el("circle", { cx: x, cy: y, r: 9 * k, fill: "none", stroke: "#fff", "stroke-width": 1.5 }, g);
    el("circle", { cx: x, cy: y, r: 5.5 * k, fill: "none", stroke: "#000", "stroke-width": 3, opacity: 0.55 }, g);
    el("circle", { cx: x, cy: y, r: 5.5 * k, fill: "none", stroke: colour, "stroke-width": 1.5 }, g);
    el("circle", { cx: x, cy: y, r: 0.9 * k, fill: colour, stroke: "none" }, g);  // the exact spot
    if (!showLabels) return;
    const t = el("text", { x: x + 8 * k, y: y - 7 * k, fill: colour, "font-size": 12 * k,
                           "stroke-width": 3 * k }, g);
    t.textContent = state.labels[i];
  });
}
function labelProblems() {  // per-index message for empty labels, or labels repeated on one camera
  const counts = {}, key = (s, i) => state.cams[i] + "/" + s.trim();
  state.labels.forEach((s, i) => { counts[key(s, i)] = (counts[key(s, i)] || 0) + 1; });
  return state.labels.map((s, i) => (!s.trim() ? "empty label" : counts[key(s, i)] > 1 ? "duplicate label" : ""));
}
function renderList() {
  const n = state.points.length, problems = labelProblems(), ids = objectIds();
  const choices = [...ids, freshObject()], choicesKey = choices.join();
  list.classList.toggle("multi", CAMS.length > 1);
  while (list.children.length > n) list.lastChild.remove();
  while (list.children.length < n) list.appendChild(makeRow());
  [...list.children].forEach((row, i) => {
    row.dataset.i = i;
    row.classList.toggle("selected", i === state.selected);
    row.classList.toggle("other-camera", !onView(i));
    const cam = row.querySelector(".cam");
    cam.hidden = CAMS.length < 2;
    cam.textContent = CAMS.length > 1 ? cameraName(state.cams[i]) : "";
    const sw = row.querySelector(".swatch");
    sw.style.background = colourOf(i);
    sw.textContent = i;
    const menu = row.querySelector("select");
    if (menu.dataset.choices !== choicesKey) {  // the objects in use, then a new one
      menu.replaceChildren(...choices.map((id, k) => {
        const opt = new Option(k < ids.length ? "obj " + id : "new", id);
        opt.style.color = PALETTE[id % PALETTE.length];
        return opt;
      }));
      menu.dataset.choices = choicesKey;
    }
    menu.value = state.objects[i];
    menu.style.color = colourOf(i);
    const input = row.querySelector("input");
    if (input.value !== state.labels[i] && document.activeElement !== input) input.value = state.labels[i];
    input.classList.toggle("bad", !!problems[i]);
    input.title = problems[i];
    const [x, y] = state.points[i];
    row.querySelector(".xy").textContent = `${x.toFixed(2)}, ${y.toFixed(2)}`;
  });
  $("count").textContent = n;
  $("empty").hidden = n > 0;
  $("objects").textContent = newObject ? `the next click starts obj ${freshObject()}`
    : !n ? "" : ids.length > 1 ? `${ids.length} objects, tracked apart` : "one object: grouped by proximity";
  $("new-object").classList.toggle("armed", newObject);
  $("new-object").setAttribute("aria-pressed", newObject);
  $("undo").disabled = !history.length;
  $("delete").disabled = state.selected < 0;
}
function render() {
  renderOverlay();
  renderList();
}
function makeRow() {
  const row = document.createElement("li");
  row.innerHTML = '<span class="swatch"></span><span class="cam" title="The camera of this point"></span>' +
                  '<input type="text" spellcheck="false" autocomplete="off">' +
                  '<select title="The object this point lies on"></select>' +
                  '<span class="xy"></span><button type="button" class="remove" title="Remove this point">×</button>';
  const idx = () => Number(row.dataset.i);
  const input = row.querySelector("input");
  row.addEventListener("pointerdown", (e) => {
    if (e.target.closest(".remove")) return;
    state.selected = idx();
    if (!onView(idx())) showCamera(state.cams[idx()]);  // a point of another camera: show its image
    render();
  });
  input.addEventListener("focus", () => { labelEdit = { i: idx(), snap: snapshot(), pushed: false }; });
  input.addEventListener("input", () => {
    if (labelEdit && !labelEdit.pushed) { pushHistory(labelEdit.snap); labelEdit.pushed = true; }
    state.labels[idx()] = input.value;
    setStatus("");
    render();
  });
  input.addEventListener("blur", () => { labelEdit = null; });
  input.addEventListener("keydown", (e) => {
    if (e.key === "Enter" || e.key === "Escape") input.blur();
  });
  const menu = row.querySelector("select");
  menu.addEventListener("change", () => {
    setObject(idx(), Number(menu.value));
    menu.blur();  // give the keys back to the page
  });
  row.querySelector(".remove").addEventListener("click", () => removePoint(idx()));
  return row;
}
function fit() {
  if (!W) return;
  const stage = $("stage"), cs = getComputedStyle(stage);
  const availW = stage.clientWidth - parseFloat(cs.paddingLeft) - parseFloat(cs.paddingRight) - 2;
  const availH = stage.clientHeight - parseFloat(cs.paddingTop) - parseFloat(cs.paddingBottom) - 2;
  const fitScale = Math.min(availW / W, availH / H);
  // integer magnification keeps every image pixel the same size on screen (crisp)
  scale = zoom !== null ? zoom : fitScale >= 1 ? Math.floor(fitScale) : fitScale;
  img.style.width = W * scale + "px";
  img.style.height = H * scale + "px";
  $("zoom-level").textContent = "×" + (Number.isInteger(scale) ? scale : scale.toFixed(2));
  render();
}
function setZoom(z, e) {  // e: keep the image point under this pointer where it is
  const stage = $("stage"), before = e && toImage(e);
  zoom = z === null ? null : Math.max(1, Math.min(32, Math.round(z)));
  fit();
  if (before) {
    const r = img.getBoundingClientRect(), s = r.width / W;
    stage.scrollLeft += r.left + (before[0] + 0.5) * s - e.clientX;
    stage.scrollTop += r.top + (before[1] + 0.5) * s - e.clientY;
  }
}
let wheel = 0;
$("stage").addEventListener("wheel", (e) => {  // wheel zooms about the pointer; Shift+wheel scrolls
  if (e.shiftKey || !W) return;
  e.preventDefault();
  wheel += e.deltaY;
  if (Math.abs(wheel) < 60) return;  // a trackpad's small pans do not zoom
  setZoom(scale + (wheel < 0 ? 1 : -1), e);
  wheel = 0;
}, { passive: false });
function setStatus(text, kind) {
  statusEl.textContent = text;
  statusEl.className = "status" + (kind ? " " + kind : "");
}

// ---- pointer: click adds at once (no dialog), drag moves -------------------------------------
svg.addEventListener("pointerdown", (e) => {
  if (e.button !== 0 || done || !W) return;
  e.preventDefault();
  if (document.activeElement && document.activeElement.blur) document.activeElement.blur();
  let i = hitTest(e), pushed = false;
  const [x, y] = toImage(e);
  if (i < 0) {
    i = addPoint(clampX(x), clampY(y));
    pushed = true;  // moving the point just added is part of adding it
  } else {
    state.selected = i;
    render();
  }
  const [px, py] = state.points[i];
  drag = { i, x0: e.clientX, y0: e.clientY, dx: px - x, dy: py - y, moved: false, pushed };
  svg.setPointerCapture(e.pointerId);
});
svg.addEventListener("pointermove", (e) => {
  const [x, y] = toImage(e);
  $("cursor").textContent = x >= -0.5 && y >= -0.5 && x < W - 0.5 && y < H - 0.5
    ? `${x.toFixed(2)}, ${y.toFixed(2)}` : "–";
  if (!drag) {
    svg.classList.toggle("over-point", hitTest(e) >= 0);
    return;
  }
  if (!drag.moved && Math.hypot(e.clientX - drag.x0, e.clientY - drag.y0) < DRAG_PX) return;
  if (!drag.moved) {
    if (!drag.pushed) pushHistory();
    drag.moved = true;
    svg.classList.add("dragging");
  }
  state.points[drag.i] = [clampX(x + drag.dx), clampY(y + drag.dy)];
  render();
});
function endDrag() {
  drag = null;
  svg.classList.remove("dragging");
}
svg.addEventListener("pointerup", endDrag);
svg.addEventListener("pointercancel", endDrag);
svg.addEventListener("pointerleave", () => { if (!drag) $("cursor").textContent = "–"; });
svg.addEventListener("contextmenu", (e) => {  // right-click a point: remove it
  e.preventDefault();
  const i = hitTest(e);
  if (i >= 0) removePoint(i);
});

// ---- keys --------------------------------------------------------------------------------------
document.addEventListener("keydown", (e) => {
  const mod = e.ctrlKey || e.metaKey;
  if (mod && e.key.toLowerCase() === "s") { e.preventDefault(); save(); return; }
  if (e.target instanceof HTMLInputElement || e.target instanceof HTMLSelectElement) return;  // their own keys
  if (mod && !e.shiftKey && e.key.toLowerCase() === "z") { e.preventDefault(); undo(); return; }
  if (mod || done) return;
  const i = state.selected >= 0 && onView(state.selected) ? state.selected : -1;
  if ((e.key === "Delete" || e.key === "Backspace") && i >= 0) { e.preventDefault(); removePoint(i); return; }
  if (e.key === "Escape") { state.selected = -1; newObject = false; render(); return; }
  if (e.key === "n" || e.key === "N") { toggleNewObject(); return; }
  if ((e.key === "c" || e.key === "C") && CAMS.length > 1) { showCamera((view + 1) % CAMS.length); return; }
  if (e.key === "+" || e.key === "=") { setZoom(scale + 1); return; }
  if (e.key === "-") { setZoom(scale - 1); return; }
  if (e.key === "0") { setZoom(null); return; }
  if (e.key === "l" || e.key === "L") { showLabels = !showLabels; render(); return; }
  const step = e.shiftKey ? 0.1 : 1;
  const nudge = { ArrowLeft: [-step, 0], ArrowRight: [step, 0], ArrowUp: [0, -step], ArrowDown: [0, step] }[e.key];
  if (nudge && i >= 0) {
    e.preventDefault();
    pushHistory();
    const [x, y] = state.points[i];
    state.points[i] = [clampX(x + nudge[0]), clampY(y + nudge[1])];
    render();
  }
});

// ---- buttons and saving ------------------------------------------------------------------------
$("undo").addEventListener("click", undo);
$("delete").addEventListener("click", () => removePoint(state.selected));
$("new-object").addEventListener("click", toggleNewObject);
$("zoom-in").addEventListener("click", () => setZoom(scale + 1));
$("zoom-out").addEventListener("click", () => setZoom(scale - 1));
$("zoom-fit").addEventListener("click", () => setZoom(null));
$("save").addEventListener("click", save);

async function save() {
  if (done) return;
  setStatus("saving…");
  let res, body;
  try {
    res = await fetch("api/save", {
      method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ points: state.points, labels: state.labels.map((s) => s.trim()),
                             // one object on each camera: no groups (the pipeline groups by proximity)
                             object_ids: severalObjects() ? state.objects : null,
                             cameras: CAMS.length > 1 ? state.cams.map((v) => CAMS[v].camera) : null }),
    });
    body = await res.json();
  } catch (err) {
    setStatus("could not reach the annotate command (has it exited?): " + err, "error");
    return;
  }
  if (!res.ok) { setStatus(body.error || "save failed", "error"); return; }
  done = true;
  document.body.classList.add("done");
  state.selected = -1;
  render();
  setStatus(`saved ${body.num_points} points to ${body.path}. The command has finished; you can close this tab.`, "ok");
}
window.addEventListener("beforeunload", (e) => {
  if (!done && state.points.length) e.preventDefault();
});
window.addEventListener("resize", fit);

// ---- cameras -----------------------------------------------------------------------------------
const cameraName = (v) => CAMS[v].camera.replace(/^observation\.images\./, "");
function severalObjects() {  // does any camera hold points on more than one object?
  return CAMS.some((_, v) => new Set(state.objects.filter((_, i) => state.cams[i] === v)).size > 1);
}
let info = null;
function showCamera(v) {
  view = v;
  W = CAMS[v].width; H = CAMS[v].height;
  svg.setAttribute("viewBox", `-0.5 -0.5 ${W} ${H}`);
  $("camera").value = v;
  $("source").textContent =
    `${info.repo_id} · episode ${info.episode} · frame ${info.frame} · ${CAMS[v].camera} · ${W}×${H}`;
  if (state.selected >= 0 && !onView(state.selected)) state.selected = -1;
  img.addEventListener("load", fit, { once: true });
  img.src = "frame.png?camera=" + v;
  fit();
}
$("camera").addEventListener("change", () => {
  showCamera(Number($("camera").value));
  $("camera").blur();  // give the keys back to the page
});

(async function init() {
  info = await (await fetch("api/info")).json();
  CAMS = info.cameras;
  $("camera").replaceChildren(...CAMS.map((c, v) => new Option(c.camera, v)));
  $("camera-pick").hidden = CAMS.length < 2;
  $("output").textContent = "→ " + info.output;
  showCamera(0);
})();
