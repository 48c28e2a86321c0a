// odisp label: the page. Every number that matters (the proposed right box, dx and dy with the
// paper's edge rules, validation, the saved file) comes from the server and so from the Rust
// library; this script only draws, edits boxes and sends requests.
'use strict';

const $ = (id) => document.getElementById(id);
const COLORS = ['#e6194b', '#3cb44b', '#4363d8', '#f58231', '#911eb4', '#42d4f4', '#f032e6',
  '#bfef45', '#fabed4', '#469990', '#dcbeff', '#9a6324', '#fffac8', '#800000', '#aaffc3', '#000075'];
const HANDLE = 6; // handle size in screen pixels

const S = {
  info: null,
  list: [],          // [{id, state, objects, pending}]
  id: null,          // current image id
  cur: null,         // {eye_width, eye_height, version, verified, objects: [...]}
  img: null,         // HTMLImageElement
  sel: -1,           // selected pair index
  eye: 'left',       // selected box of the pair
  dirty: false,
  undo: [],
  zoom: 1,
  drawMode: false,
  drag: null,
  classIdx: 0,
  live: null,        // live disparity of the selected pair {dx, dy, x_rule, y_rule}
  liveBusy: false, liveAgain: false,
  saving: null,
};

// ---------- requests ----------
async function api(method, path, body) {
  const opt = { method, headers: {} };
  if (body !== undefined) { opt.headers['Content-Type'] = 'application/json'; opt.body = JSON.stringify(body); }
  const r = await fetch(path, opt);
  let data = null;
  try { data = await r.json(); } catch (_) { data = { error: `HTTP ${r.status}` }; }
  if (!r.ok) { const e = new Error(data.error || `HTTP ${r.status}`); e.status = r.status; e.data = data; throw e; }
  return data;
}

function status(msg) { $('status').textContent = msg; }

function banner(text, actions, kind) {
  $('banner').hidden = false;
  $('banner').className = kind || '';
  $('banner-text').textContent = text;
  const a = $('banner-actions');
  a.innerHTML = '';
  for (const [label, fn] of actions || []) {
    const b = document.createElement('button');
    b.textContent = label;
    b.onclick = () => { hideBanner(); fn(); };
    a.appendChild(b);
  }
}
function hideBanner() { $('banner').hidden = true; }

// ---------- geometry helpers (display only) ----------
const clone = (o) => JSON.parse(JSON.stringify(o));
const norm = (b) => [Math.min(b[0], b[2]), Math.min(b[1], b[3]), Math.max(b[0], b[2]), Math.max(b[1], b[3])];
const round2 = (v) => Math.round(v * 100) / 100;
function clampBox(b) {
  const W = S.cur.eye_width, H = S.cur.eye_height;
  let [x0, y0, x1, y1] = norm(b);
  x0 = Math.max(0, Math.min(W, x0)); x1 = Math.max(0, Math.min(W, x1));
  y0 = Math.max(0, Math.min(H, y0)); y1 = Math.max(0, Math.min(H, y1));
  return [round2(x0), round2(y0), round2(x1), round2(y1)];
}
function shiftInside(b, dx, dy) {
  const W = S.cur.eye_width, H = S.cur.eye_height;
  dx = Math.max(-b[0], Math.min(W - b[2], dx));
  dy = Math.max(-b[1], Math.min(H - b[3], dy));
  return [round2(b[0] + dx), round2(b[1] + dy), round2(b[2] + dx), round2(b[3] + dy)];
}
// a box of eye `eye` in stacked-image pixels
function stacked(b, eye) { const o = eye === 'right' ? S.cur.eye_height : 0; return [b[0], b[1] + o, b[2], b[3] + o]; }

// ---------- state changes ----------
function snapshot() {
  S.undo.push(JSON.stringify({ objects: S.cur.objects, verified: S.cur.verified, sel: S.sel, eye: S.eye }));
  if (S.undo.length > 200) S.undo.shift();
}
function changed() { S.dirty = true; refreshLive(); render(); }
function undo() {
  const u = S.undo.pop();
  if (!u) { status('nothing to undo'); return; }
  const s = JSON.parse(u);
  S.cur.objects = s.objects; S.cur.verified = s.verified; S.sel = s.sel; S.eye = s.eye;
  changed();
  status('undone');
}
function select(i, eye) {
  S.sel = i;
  if (eye) S.eye = eye;
  if (i >= 0 && S.eye === 'right' && !S.cur.objects[i].right) S.eye = 'left';
  if (i >= 0) {
    const k = S.info.classes.indexOf(S.cur.objects[i].name);
    if (k >= 0) S.classIdx = k;
  }
  refreshLive();
  render();
}
function selectedBox() {
  if (S.sel < 0) return null;
  const o = S.cur.objects[S.sel];
  return S.eye === 'right' ? o.right : o.left;
}
function setSelectedBox(b) {
  const o = S.cur.objects[S.sel];
  if (S.eye === 'right') o.right = b; else o.left = b;
}

// live dx, dy of the selected pair by the library's definition (one request in flight)
async function refreshLive() {
  if (!S.cur || S.sel < 0 || !S.cur.objects[S.sel] || !S.cur.objects[S.sel].right) { S.live = null; renderSide(); return; }
  if (S.liveBusy) { S.liveAgain = true; return; }
  S.liveBusy = true;
  try {
    do {
      S.liveAgain = false;
      const o = S.cur.objects[S.sel];
      if (!o || !o.right) { S.live = null; break; }
      const d = await api('POST', '/api/disparity', { eye_width: S.cur.eye_width, eye_height: S.cur.eye_height, left: o.left, right: o.right });
      o.dx = d.dx; o.dy = d.dy;
      S.live = d;
    } while (S.liveAgain);
  } catch (e) { status(`disparity: ${e.message}`); }
  S.liveBusy = false;
  renderSide();
}

async function proposeFor(i) {
  const o = S.cur.objects[i];
  const id = S.id;
  status('proposing the right box…');
  try {
    const p = await api('POST', '/api/propose', { id, left: o.left });
    if (S.id !== id || S.cur.objects[i] !== o) return;
    o.right = p.right;
    S.eye = 'right';
    status(`right box proposed: shift ${p.shift_x.toFixed(2)}, ${p.shift_y.toFixed(2)} px, match score ${p.score.toFixed(2)}; adjust it with the mouse or the arrow keys`);
  } catch (e) {
    status(`no proposal (${e.message}): draw the right box on the right eye`);
  }
  changed();
}

function addObject(left) {
  snapshot();
  const name = S.info.classes[S.classIdx] || S.info.classes[0];
  S.cur.objects.push({ name, left, right: null, truncated: false, difficult: false, pose: 'Unspecified' });
  S.sel = S.cur.objects.length - 1;
  S.eye = 'left';
  changed();
  proposeFor(S.sel);
}

function deleteSelected() {
  if (S.sel < 0) return;
  snapshot();
  S.cur.objects.splice(S.sel, 1);
  S.sel = Math.min(S.sel, S.cur.objects.length - 1);
  changed();
}

function duplicateSelected() {
  if (S.sel < 0) return;
  snapshot();
  const o = clone(S.cur.objects[S.sel]);
  o.left = shiftInside(o.left, 10, 10);
  if (o.right) o.right = shiftInside(o.right, 10, 10);
  S.cur.objects.push(o);
  S.sel = S.cur.objects.length - 1;
  changed();
}

function nudge(dx, dy) {
  const b = selectedBox();
  if (!b) { status('select a box first (click it, or Tab)'); return; }
  snapshot();
  setSelectedBox(shiftInside(b, dx, dy));
  changed();
}

function setClass(k) {
  if (k >= S.info.classes.length) return;
  S.classIdx = k;
  if (S.sel >= 0 && S.cur.objects[S.sel].name !== S.info.classes[k]) {
    snapshot();
    S.cur.objects[S.sel].name = S.info.classes[k];
    changed();
  } else renderSide();
}

function toggleVerified() {
  snapshot();
  S.cur.verified = !S.cur.verified;
  changed();
  status(S.cur.verified ? 'marked verified (saved with the file)' : 'verified mark removed');
}

function cycleSelection(back) {
  const n = S.cur.objects.length;
  if (!n) return;
  const slots = [];
  S.cur.objects.forEach((o, i) => { slots.push([i, 'left']); if (o.right) slots.push([i, 'right']); });
  let at = slots.findIndex(([i, e]) => i === S.sel && e === S.eye);
  at = at < 0 ? 0 : (at + (back ? slots.length - 1 : 1)) % slots.length;
  select(slots[at][0], slots[at][1]);
}

// ---------- saving and navigation ----------
async function save(force) {
  if (!S.cur) return false;
  const body = {
    version: S.cur.version, verified: S.cur.verified, force: !!force,
    objects: S.cur.objects.map((o) => ({ name: o.name, left: o.left, right: o.right, truncated: o.truncated, difficult: o.difficult, pose: o.pose })),
  };
  const id = S.id;
  try {
    const r = await api('PUT', `/api/annotation/${encodeURIComponent(id)}`, body);
    if (S.id === id) {
      S.cur.version = r.version;
      S.cur.objects.forEach((o, i) => { o.dx = r.objects[i].dx; o.dy = r.objects[i].dy; });
      S.dirty = false;
    }
    const item = S.list.find((x) => x.id === id);
    if (item) {
      item.objects = r.objects.length;
      item.pending = r.objects.filter((o) => !o.right).length;
      item.state = r.verified ? 'verified' : (r.objects.length ? 'labelled' : 'none');
    }
    hideBanner();
    status(`saved ${id} (${r.objects.length} pairs)`);
    renderList(); render();
    return true;
  } catch (e) {
    if (e.status === 409) {
      const disk = e.data.disk ? `${e.data.disk.length} pairs on disk` : 'the file is gone from disk';
      banner(`Not saved: ${e.message} (${disk}).`, [
        ['Reload from disk (drop my changes)', () => open(id, true)],
        ['Overwrite with mine', () => save(true)],
      ]);
    } else {
      banner(`Not saved: ${e.message}`, []);
    }
    status(`save failed: ${e.message}`);
    return false;
  }
}

async function leaveCurrent() {
  if (!S.dirty) return true;
  if ($('autosave').checked) return save(false);
  return window.confirm(`${S.id} has unsaved changes. Leave without saving?`);
}

function visibleList() {
  const f = $('filter').value, q = $('search').value.trim().toLowerCase();
  return S.list.filter((x) => (f === 'all' || (f === 'pending' ? x.pending > 0 : x.state === f)) && (!q || x.id.toLowerCase().includes(q)));
}

async function step(delta) {
  const v = visibleList();
  if (!v.length) return;
  let at = v.findIndex((x) => x.id === S.id);
  at = at < 0 ? 0 : at + delta;
  if (at < 0 || at >= v.length) { status(delta > 0 ? 'last image' : 'first image'); return; }
  await open(v[at].id);
}

async function open(id, discard) {
  if (!discard && id !== S.id && !(await leaveCurrent())) return;
  status(`loading ${id}…`);
  let a;
  try { a = await api('GET', `/api/annotation/${encodeURIComponent(id)}`); } catch (e) {
    banner(`Cannot open ${id}: ${e.message}`, []);
    status(`cannot open ${id}`);
    return;
  }
  const img = new Image();
  img.src = `/api/image/${encodeURIComponent(id)}?v=${Date.now()}`;
  try { await img.decode(); } catch (_) { banner(`Cannot show the image of ${id}`, []); return; }
  S.id = id; S.cur = a; S.img = img; S.sel = -1; S.eye = 'left'; S.dirty = false; S.undo = []; S.live = null;
  S.drawMode = false;
  if (!S.zoomSet) fit();
  hideBanner();
  if (a.warnings.length) banner(a.warnings.join('\n'), [], 'info');
  $('image-name').textContent = id;
  const pending = a.objects.filter((o) => !o.right).length;
  status(`${id}: ${a.objects.length} pairs${pending ? `, ${pending} waiting for a right box (select one and press p, or draw it on the right eye)` : ''}`);
  renderList(); render();
  $('canvas').focus();
}

// ---------- drawing ----------
function fit() {
  if (!S.img) return;
  const sc = $('scroller');
  const z = Math.min((sc.clientWidth - 4) / S.img.naturalWidth, (sc.clientHeight - 4) / S.img.naturalHeight);
  setZoom(Math.max(0.1, Math.min(8, z)), false);
}
function setZoom(z, user) {
  S.zoom = Math.max(0.1, Math.min(16, z));
  if (user) S.zoomSet = true;
  $('zoom-level').textContent = `${Math.round(S.zoom * 100)}%`;
  render();
}

function render() {
  const c = $('canvas');
  if (!S.cur || !S.img) return;
  const W = S.img.naturalWidth, H = S.img.naturalHeight, z = S.zoom;
  c.width = Math.round(W * z); c.height = Math.round(H * z);
  c.className = S.drawMode ? 'draw' : '';
  const g = c.getContext('2d');
  g.imageSmoothingEnabled = z < 2;
  g.drawImage(S.img, 0, 0, c.width, c.height);
  // the eyes' border
  const eh = S.cur.eye_height * z;
  g.fillStyle = 'rgba(255,255,255,0.85)';
  g.fillRect(0, eh - 1.5, c.width, 3);
  g.font = 'bold 12px sans-serif';
  for (const [t, y] of [['LEFT eye', 4], ['RIGHT eye', eh + 4]]) {
    g.fillStyle = 'rgba(0,0,0,0.6)'; g.fillRect(4, y, 70, 16);
    g.fillStyle = '#fff'; g.fillText(t, 8, y + 12);
  }
  S.cur.objects.forEach((o, i) => {
    const col = COLORS[i % COLORS.length], sel = i === S.sel;
    for (const eye of ['left', 'right']) {
      const b = o[eye];
      if (!b) continue;
      const [x0, y0, x1, y1] = stacked(b, eye).map((v) => v * z);
      g.lineWidth = sel ? 3 : 1.5;
      g.strokeStyle = col;
      g.setLineDash(!o.right ? [6, 4] : []);
      g.strokeRect(x0, y0, x1 - x0, y1 - y0);
      g.setLineDash([]);
      if (eye === 'left' || sel) {
        const label = eye === 'left' ? `${i + 1} ${o.name}` : `dx ${o.dx != null ? o.dx.toFixed(1) : '?'}`;
        g.font = '11px sans-serif';
        const tw = g.measureText(label).width + 6;
        g.fillStyle = col; g.fillRect(x0, Math.max(0, y0 - 14), tw, 14);
        g.fillStyle = '#fff'; g.fillText(label, x0 + 3, Math.max(0, y0 - 14) + 11);
      }
      if (sel && S.eye === eye) {
        g.fillStyle = '#fff'; g.strokeStyle = '#000'; g.lineWidth = 1;
        for (const [hx, hy] of [[x0, y0], [x1, y0], [x0, y1], [x1, y1]]) {
          g.fillRect(hx - HANDLE / 2, hy - HANDLE / 2, HANDLE, HANDLE);
          g.strokeRect(hx - HANDLE / 2, hy - HANDLE / 2, HANDLE, HANDLE);
        }
      }
    }
  });
  if (S.drag && S.drag.kind === 'draw' && S.drag.box) {
    const [x0, y0, x1, y1] = stacked(S.drag.box, S.drag.eye).map((v) => v * z);
    g.strokeStyle = '#fff'; g.lineWidth = 1; g.setLineDash([4, 3]);
    g.strokeRect(x0, y0, x1 - x0, y1 - y0); g.setLineDash([]);
  }
  $('dirty').textContent = S.dirty ? '● unsaved' : '';
  $('verified-mark').textContent = S.cur.verified ? '✓ verified' : '';
  document.title = `${S.dirty ? '* ' : ''}${S.id} — odisp label`;
  renderSide();
}

function renderSide() {
  const cl = $('classes');
  cl.innerHTML = '';
  (S.info ? S.info.classes : []).forEach((c, k) => {
    const li = document.createElement('li');
    li.textContent = c + (k < 9 ? `  [${k + 1}]` : '');
    if (k === S.classIdx) li.className = 'current';
    li.onclick = () => { setClass(k); $('canvas').focus(); };
    cl.appendChild(li);
  });
  const ol = $('objects');
  ol.innerHTML = '';
  if (!S.cur) return;
  S.cur.objects.forEach((o, i) => {
    const li = document.createElement('li');
    const sw = document.createElement('span');
    sw.className = 'sw'; sw.style.background = COLORS[i % COLORS.length];
    li.appendChild(sw);
    li.appendChild(document.createTextNode(`${o.name}  ${o.right ? `dx ${o.dx != null ? o.dx.toFixed(2) : '?'}` : '(no right box)'}`));
    if (i === S.sel) li.className = 'current';
    li.onclick = () => { select(i, S.eye); $('canvas').focus(); };
    ol.appendChild(li);
  });
  const s = $('selection');
  if (S.sel < 0 || !S.cur.objects[S.sel]) { s.className = 'muted'; s.textContent = 'none: draw a box on the left eye (drag, or w then drag)'; return; }
  const o = S.cur.objects[S.sel];
  const f = (b) => (b ? b.map((v) => v.toFixed(2)).join(', ') : '—');
  const d = S.live;
  s.className = '';
  s.innerHTML = '';
  const t = document.createElement('table');
  const rows = [
    ['class', o.name],
    ['editing', `${S.eye} box (Tab switches)`],
    ['left', f(o.left)],
    ['right', f(o.right)],
    ['dx', d ? `${d.dx.toFixed(2)} px (${d.x_rule.replace('_', ' ')})` : (o.right ? '…' : 'no right box')],
    ['dy', d ? `${d.dy.toFixed(2)} px (${d.y_rule.replace('_', ' ')})` : ''],
  ];
  for (const [k, v] of rows) {
    const tr = document.createElement('tr');
    const a = document.createElement('td'); a.textContent = k;
    const b = document.createElement('td'); b.textContent = v;
    if (k === 'dx' || k === 'class') b.className = 'big';
    tr.appendChild(a); tr.appendChild(b); t.appendChild(tr);
  }
  s.appendChild(t);
}

function renderList() {
  const ul = $('list');
  ul.innerHTML = '';
  const marks = { none: '○', labelled: '◐', verified: '●', broken: '⚠' };
  for (const x of visibleList()) {
    const li = document.createElement('li');
    li.className = `${x.state}${x.id === S.id ? ' current' : ''}`;
    const st = document.createElement('span'); st.className = 'st'; st.textContent = marks[x.state] || '?';
    li.appendChild(st);
    li.appendChild(document.createTextNode(` ${x.id}${x.objects ? ` (${x.objects})` : ''}`));
    li.title = `${x.state}${x.pending ? `, ${x.pending} waiting for a right box` : ''}`;
    li.onclick = () => open(x.id);
    ul.appendChild(li);
    if (x.id === S.id) li.scrollIntoView({ block: 'nearest' });
  }
  const n = (k) => S.list.filter((x) => x.state === k).length;
  $('counts').textContent = `${S.list.length} images: ${n('none')} without labels, ${n('labelled')} labelled, ${n('verified')} verified`;
}

// ---------- mouse ----------
function imagePoint(ev) {
  const r = $('canvas').getBoundingClientRect();
  return [(ev.clientX - r.left) / S.zoom, (ev.clientY - r.top) / S.zoom];
}
function eyeOf(y) { return y < S.cur.eye_height ? 'left' : 'right'; }
function inEye(p, eye) { return [p[0], eye === 'right' ? p[1] - S.cur.eye_height : p[1]]; }

function hit(p) {
  const tol = HANDLE / S.zoom;
  // handles of the selected box first
  const sb = selectedBox();
  if (sb) {
    const [x0, y0, x1, y1] = stacked(sb, S.eye);
    const corners = [[x0, y0, 'nw'], [x1, y0, 'ne'], [x0, y1, 'sw'], [x1, y1, 'se']];
    for (const [hx, hy, k] of corners) if (Math.abs(p[0] - hx) <= tol && Math.abs(p[1] - hy) <= tol) return { i: S.sel, eye: S.eye, corner: k };
  }
  // the smallest box under the point
  let best = null;
  S.cur.objects.forEach((o, i) => {
    for (const eye of ['left', 'right']) {
      if (!o[eye]) continue;
      const [x0, y0, x1, y1] = stacked(o[eye], eye);
      if (p[0] >= x0 && p[0] <= x1 && p[1] >= y0 && p[1] <= y1) {
        const area = (x1 - x0) * (y1 - y0);
        if (!best || area < best.area) best = { i, eye, area };
      }
    }
  });
  return best;
}

function onDown(ev) {
  if (!S.cur) return;
  $('canvas').focus();
  const p = imagePoint(ev);
  if (ev.button === 1 || (ev.button === 0 && ev.altKey)) {
    S.drag = { kind: 'pan', sx: ev.clientX, sy: ev.clientY, sl: $('scroller').scrollLeft, st: $('scroller').scrollTop };
    $('canvas').className = 'pan';
    ev.preventDefault();
    return;
  }
  if (ev.button !== 0) return;
  const eye = eyeOf(p[1]);
  const h = S.drawMode ? null : hit(p);
  if (h) {
    select(h.i, h.eye);
    const box = h.eye === 'right' ? S.cur.objects[h.i].right : S.cur.objects[h.i].left;
    S.drag = { kind: h.corner ? 'resize' : 'move', corner: h.corner, start: p, orig: box.slice(), before: JSON.stringify({ objects: S.cur.objects, verified: S.cur.verified, sel: S.sel, eye: S.eye }), moved: false };
    return;
  }
  // draw: a new pair on the left eye, or the missing right box of the selected pair on the right
  if (eye === 'right' && !(S.sel >= 0 && !S.cur.objects[S.sel].right)) {
    status('draw new boxes on the left eye (top); the right box is proposed. To draw a right box yourself, select a pair without one first.');
    select(-1);
    return;
  }
  S.drag = { kind: 'draw', eye, start: inEye(p, eye), box: null, target: eye === 'right' ? S.sel : -1 };
}

function onMove(ev) {
  if (!S.drag) return;
  if (S.drag.kind === 'pan') {
    $('scroller').scrollLeft = S.drag.sl - (ev.clientX - S.drag.sx);
    $('scroller').scrollTop = S.drag.st - (ev.clientY - S.drag.sy);
    return;
  }
  const p = imagePoint(ev);
  if (S.drag.kind === 'draw') {
    const q = inEye(p, S.drag.eye);
    S.drag.box = clampBox([S.drag.start[0], S.drag.start[1], q[0], q[1]]);
    render();
    return;
  }
  const dx = p[0] - S.drag.start[0], dy = p[1] - S.drag.start[1];
  const o = S.drag.orig;
  let b;
  if (S.drag.kind === 'move') b = shiftInside(o, dx, dy);
  else {
    b = o.slice();
    if (S.drag.corner.includes('w')) b[0] = o[0] + dx; else b[2] = o[2] + dx;
    if (S.drag.corner.includes('n')) b[1] = o[1] + dy; else b[3] = o[3] + dy;
    b = clampBox(b);
  }
  S.drag.moved = S.drag.moved || Math.abs(dx) > 0 || Math.abs(dy) > 0;
  setSelectedBox(b);
  refreshLive();
  render();
}

function onUp() {
  const d = S.drag;
  S.drag = null;
  if (!d) return;
  if (d.kind === 'pan') { render(); return; }
  if (d.kind === 'draw') {
    S.drawMode = false;
    const b = d.box;
    if (!b || b[2] - b[0] < 2 || b[3] - b[1] < 2) { render(); return; }
    if (d.target >= 0) {
      snapshot();
      S.cur.objects[d.target].right = b;
      S.eye = 'right';
      changed();
    } else addObject(b);
    return;
  }
  if (d.moved) {
    S.undo.push(d.before);
    const b = selectedBox();
    if (b[2] - b[0] < 1 || b[3] - b[1] < 1) { undo(); status('a box must be at least 1 px wide and tall'); return; }
    changed();
  }
}

// ---------- keys ----------
function onKey(ev) {
  const tag = (ev.target.tagName || '').toLowerCase();
  if (tag === 'input' || tag === 'select' || tag === 'textarea') {
    if (ev.key === 'Escape') ev.target.blur();
    return;
  }
  if (!S.cur) return;
  const ctrl = ev.ctrlKey || ev.metaKey;
  const k = ev.key;
  let handled = true;
  if (ctrl && (k === 's' || k === 'S')) save(false);
  else if (ctrl && (k === 'z' || k === 'Z')) undo();
  else if (ctrl && (k === 'd' || k === 'D')) duplicateSelected();
  else if (ctrl) handled = false;
  else if (k === 'w' || k === 'W') { S.drawMode = true; render(); status('draw mode: drag a box on the left eye'); }
  else if (k === 'd' || k === 'D') step(1);
  else if (k === 'a' || k === 'A') step(-1);
  else if (k === 'Delete' || k === 'Backspace') deleteSelected();
  else if (k === ' ') toggleVerified();
  else if (k === 'ArrowLeft') nudge(ev.shiftKey ? -10 : -1, 0);
  else if (k === 'ArrowRight') nudge(ev.shiftKey ? 10 : 1, 0);
  else if (k === 'ArrowUp') nudge(0, ev.shiftKey ? -10 : -1);
  else if (k === 'ArrowDown') nudge(0, ev.shiftKey ? 10 : 1);
  else if (k === 'Tab') cycleSelection(ev.shiftKey);
  else if (k === 'p' || k === 'P') { if (S.sel >= 0) { snapshot(); proposeFor(S.sel); } }
  else if (k >= '1' && k <= '9') setClass(Number(k) - 1);
  else if (k === '=' || k === '+') setZoom(S.zoom * 1.25, true);
  else if (k === '-' || k === '_') setZoom(S.zoom / 1.25, true);
  else if (k === 'f' || k === 'F') { S.zoomSet = false; fit(); }
  else if (k === '?') $('help').classList.toggle('hidden');
  else if (k === 'Escape') { S.drawMode = false; S.drag = null; select(-1); }
  else handled = false;
  if (handled) ev.preventDefault();
}

// ---------- start ----------
async function start() {
  try {
    S.info = await api('GET', '/api/info');
    S.list = await api('GET', '/api/images');
  } catch (e) { status(`cannot reach the server: ${e.message}`); return; }
  $('folder').textContent = S.info.folder;
  $('autosave').checked = S.info.autosave;
  const c = $('canvas');
  c.addEventListener('mousedown', onDown);
  window.addEventListener('mousemove', onMove);
  window.addEventListener('mouseup', onUp);
  c.addEventListener('contextmenu', (e) => e.preventDefault());
  $('scroller').addEventListener('wheel', (ev) => {
    if (!ev.ctrlKey) return;
    ev.preventDefault();
    setZoom(S.zoom * (ev.deltaY < 0 ? 1.15 : 1 / 1.15), true);
  }, { passive: false });
  window.addEventListener('keydown', onKey);
  window.addEventListener('beforeunload', (e) => { if (S.dirty) { e.preventDefault(); e.returnValue = ''; } });
  window.addEventListener('resize', () => { if (!S.zoomSet) fit(); });
  $('zoom-in').onclick = () => setZoom(S.zoom * 1.25, true);
  $('zoom-out').onclick = () => setZoom(S.zoom / 1.25, true);
  $('zoom-fit').onclick = () => { S.zoomSet = false; fit(); };
  $('save').onclick = () => save(false);
  $('help-toggle').onclick = () => $('help').classList.toggle('hidden');
  $('banner-close').onclick = hideBanner;
  $('filter').onchange = renderList;
  $('search').oninput = renderList;
  $('new-class').addEventListener('keydown', async (ev) => {
    if (ev.key !== 'Enter') return;
    try {
      const r = await api('POST', '/api/classes', { name: ev.target.value });
      S.info.classes = r.classes;
      S.classIdx = r.classes.indexOf(ev.target.value.trim());
      ev.target.value = '';
      renderSide();
      $('canvas').focus();
    } catch (e) { status(e.message); }
  });
  renderList();
  if (S.list.length) await open(S.list[0].id);
  else status('this folder holds no images');
}

// for tests and scripting: a read-only view of the page's state
window.odisp = {
  state: () => ({ id: S.id, zoom: S.zoom, dirty: S.dirty, sel: S.sel, eye: S.eye, verified: S.cur && S.cur.verified, version: S.cur && S.cur.version, live: S.live, objects: S.cur ? clone(S.cur.objects) : [], list: clone(S.list), classes: S.info ? S.info.classes.slice() : [] }),
};

start();
