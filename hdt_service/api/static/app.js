// hdt dashboard: live views of the cell from /ws/twin, alerts from /ws/alerts, tasks and history over REST.
// Plain browser JavaScript, no build step. World frame: metres, z up, robot base at the origin.
"use strict";

const BONES = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 8, 11, 12, 8, 14, 15]; // H36M-17 parent of each joint
const VIEW = {
  top: { h: 0, v: 1, hmin: -0.8, hmax: 2.2, vmin: -1.1, vmax: 1.1, label: ["x", "y"] },
  side: { h: 0, v: 2, hmin: -0.8, hmax: 2.2, vmin: -0.1, vmax: 2.0, label: ["x", "z"] },
};
const css = (name) => getComputedStyle(document.documentElement).getPropertyValue(name).trim();
const $ = (id) => document.getElementById(id);
const state = { snap: null, dirty: true, token: "", alertLevel: "clear" };

// ---------------------------------------------------------------- token --
function initToken() {
  const m = location.hash.match(/token=([^&]+)/);
  if (m) {
    sessionStorage.setItem("hdt-token", decodeURIComponent(m[1]));
    history.replaceState(null, "", location.pathname + location.search);
  }
  state.token = sessionStorage.getItem("hdt-token") || "";
  const input = $("token");
  input.value = state.token;
  input.addEventListener("change", () => {
    state.token = input.value.trim();
    sessionStorage.setItem("hdt-token", state.token);
  });
  $("token-form").addEventListener("submit", (e) => e.preventDefault());
}

async function api(path, options = {}) {
  const headers = { ...(options.headers || {}) };
  if (options.body !== undefined) headers["Content-Type"] = "application/json";
  if (options.auth && state.token) headers["Authorization"] = "Bearer " + state.token;
  const r = await fetch(path, { method: options.method || "GET", headers, body: options.body });
  let data = null;
  try { data = await r.json(); } catch (_) { /* not JSON */ }
  return { ok: r.ok, status: r.status, data };
}

// ------------------------------------------------------------ websocket --
function connect(path, onFrame, onState) {
  let delay = 500;
  const open = () => {
    const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + path);
    ws.onopen = () => { delay = 500; onState && onState(true); };
    ws.onmessage = (ev) => { try { onFrame(JSON.parse(ev.data)); } catch (e) { console.warn(e); } };
    ws.onclose = () => { onState && onState(false); setTimeout(open, delay); delay = Math.min(delay * 2, 5000); };
  };
  open();
}

function byKind(snap) {
  const out = { skeletons: [], objects: [], robot: null, plan: null, safety: null, scene: null };
  for (const [key, entry] of Object.entries(snap.streams || {})) {
    const m = entry.message;
    switch (m.schema) {
      case "hdt.skeleton/1": out.skeletons.push({ m, stale: entry.stale, age: entry.age_s }); break;
      case "hdt.object_pose/1": out.objects.push({ m, stale: entry.stale }); break;
      case "hdt.robot_state/1": out.robot = { m, stale: entry.stale, age: entry.age_s }; break;
      case "hdt.plan/1": out.plan = { m, stale: entry.stale }; break;
      case "hdt.safety/1": out.safety = { m, stale: entry.stale, age: entry.age_s }; break;
      case "hdt.scene/1": out.scene = { m, stale: entry.stale }; break;
      default: void key;
    }
  }
  return out;
}

// --------------------------------------------------------------- views --
function fit(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(canvas.clientWidth * dpr)), h = Math.max(1, Math.round(canvas.clientHeight * dpr));
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  return dpr;
}

function projector(canvas, view) {
  const pad = 18 * (window.devicePixelRatio || 1);
  const sx = (canvas.width - 2 * pad) / (view.hmax - view.hmin), sy = (canvas.height - 2 * pad) / (view.vmax - view.vmin);
  const s = Math.min(sx, sy);
  const ox = (canvas.width - s * (view.hmax - view.hmin)) / 2, oy = (canvas.height - s * (view.vmax - view.vmin)) / 2;
  const p = (q) => [ox + (q[view.h] - view.hmin) * s, canvas.height - oy - (q[view.v] - view.vmin) * s];
  p.scale = s;
  return p;
}

function drawGrid(ctx, canvas, view, p, dpr) {
  ctx.strokeStyle = css("--line"); ctx.lineWidth = 1 * dpr; ctx.fillStyle = css("--muted");
  ctx.font = `${11 * dpr}px system-ui`;
  for (let x = Math.ceil(view.hmin * 2) / 2; x <= view.hmax; x += 0.5) {
    const [a, b] = [p(vec(view, x, view.vmin)), p(vec(view, x, view.vmax))];
    line(ctx, a, b); ctx.fillText(`${x.toFixed(1)}`, a[0] + 2 * dpr, a[1] - 3 * dpr);
  }
  for (let y = Math.ceil(view.vmin * 2) / 2; y <= view.vmax; y += 0.5) {
    const [a, b] = [p(vec(view, view.hmin, y)), p(vec(view, view.hmax, y))];
    line(ctx, a, b); ctx.fillText(`${y.toFixed(1)}`, a[0] + 2 * dpr, a[1] - 3 * dpr);
  }
  ctx.fillText(`${view.label[0]} →`, canvas.width - 28 * dpr, canvas.height - 6 * dpr);
  ctx.fillText(`${view.label[1]} ↑`, canvas.width - 28 * dpr, 14 * dpr);
}

function vec(view, hv, vv) { const q = [0, 0, 0]; q[view.h] = hv; q[view.v] = vv; return q; }
function line(ctx, a, b) { ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke(); }
function dot(ctx, a, r) { ctx.beginPath(); ctx.arc(a[0], a[1], r, 0, 2 * Math.PI); ctx.fill(); }

function drawView(canvas, k) {
  const view = VIEW[canvas.dataset.view];
  const dpr = fit(canvas);
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const p = projector(canvas, view);
  drawGrid(ctx, canvas, view, p, dpr);
  ctx.lineCap = "round"; ctx.lineJoin = "round";
  const robot = k.robot && k.robot.m;
  // separation zone: the protective separation distance around every robot point, in the alert's colour
  if (k.safety && robot) {
    const s = k.safety.m, pts = robot.link_positions.length ? robot.link_positions : [robot.ee_position];
    ctx.fillStyle = css("--" + s.alert); ctx.globalAlpha = k.safety.stale ? 0.08 : 0.18;
    for (const q of [...pts, robot.ee_position]) dot(ctx, p(q), Math.max(2, s.separation_limit * p.scale));
    ctx.globalAlpha = 1;
  }
  if (k.scene) {  // obstacles, target (P_t) and place (P_p)
    const sc = k.scene.m;
    ctx.strokeStyle = css("--muted"); ctx.lineWidth = 1 * dpr;
    for (const c of sc.obstacles) { ctx.lineWidth = Math.max(1, 2 * c.radius * p.scale); line(ctx, p(c.a), p(c.b)); }
    ctx.strokeStyle = css("--target"); ctx.lineWidth = 2 * dpr;
    for (const q of [sc.target, sc.place].filter(Boolean)) {
      const a = p(q); line(ctx, [a[0] - 6 * dpr, a[1]], [a[0] + 6 * dpr, a[1]]); line(ctx, [a[0], a[1] - 6 * dpr], [a[0], a[1] + 6 * dpr]);
    }
  }
  if (k.plan && k.plan.m.waypoints.length) {
    ctx.strokeStyle = css("--path"); ctx.lineWidth = 2 * dpr; ctx.setLineDash([6 * dpr, 4 * dpr]);
    ctx.beginPath();
    k.plan.m.waypoints.forEach((w, i) => { const a = p(w.position); i ? ctx.lineTo(a[0], a[1]) : ctx.moveTo(a[0], a[1]); });
    ctx.stroke(); ctx.setLineDash([]);
  }
  for (const o of k.objects) {
    ctx.fillStyle = css("--object"); ctx.globalAlpha = o.stale ? 0.4 : 1;
    const a = p(o.m.position); ctx.fillRect(a[0] - 4 * dpr, a[1] - 4 * dpr, 8 * dpr, 8 * dpr);
    ctx.fillText(o.m.id, a[0] + 6 * dpr, a[1] - 6 * dpr); ctx.globalAlpha = 1;
  }
  if (robot) {
    const chain = robot.link_positions.length ? [...robot.link_positions, robot.ee_position] : [[0, 0, 0], robot.ee_position];
    ctx.strokeStyle = css("--robot"); ctx.fillStyle = css("--robot"); ctx.lineWidth = 5 * dpr;
    ctx.globalAlpha = k.robot.stale ? 0.4 : 1;
    ctx.beginPath();
    chain.forEach((q, i) => { const a = p(q); i ? ctx.lineTo(a[0], a[1]) : ctx.moveTo(a[0], a[1]); });
    ctx.stroke();
    chain.forEach((q) => dot(ctx, p(q), 3.5 * dpr));
    ctx.strokeStyle = robot.protective_stop ? css("--stop") : css("--ink"); ctx.lineWidth = 2 * dpr;
    const e = p(robot.ee_position); ctx.beginPath(); ctx.arc(e[0], e[1], (4 + 5 * robot.gripper) * dpr, 0, 2 * Math.PI); ctx.stroke();
    ctx.globalAlpha = 1;
  }
  for (const sk of k.skeletons) {
    const j = sk.m.joints;
    ctx.strokeStyle = sk.stale ? css("--muted") : css("--human"); ctx.fillStyle = ctx.strokeStyle;
    ctx.lineWidth = 3 * dpr; ctx.setLineDash(sk.stale ? [4 * dpr, 4 * dpr] : []);
    for (let i = 1; i < j.length; i++) line(ctx, p(j[BONES[i]]), p(j[i]));
    ctx.setLineDash([]);
    dot(ctx, p(j[10]), 4 * dpr);
  }
}

function render() {
  if (state.dirty && state.snap) {
    const k = byKind(state.snap);
    for (const c of document.querySelectorAll("canvas[data-view]")) drawView(c, k);
    panels(k);
    state.dirty = false;
  }
  requestAnimationFrame(render);
}

// -------------------------------------------------------------- panels --
const fmt = (v, d = 3) => (v === null || v === undefined ? "–" : Number(v).toFixed(d));
const vec3 = (q) => (q ? `(${q.map((x) => x.toFixed(3)).join(", ")})` : "–");
function rows(el, pairs) {
  el.replaceChildren(...pairs.flatMap(([k, v, cls]) => {
    const dt = document.createElement("dt"), dd = document.createElement("dd");
    dt.textContent = k; dd.textContent = v; if (cls) dd.className = cls;
    return [dt, dd];
  }));
}

function panels(k) {
  if (k.robot) {
    const r = k.robot.m;
    rows($("robot"), [
      ["model", r.model], ["age", `${fmt(k.robot.age, 2)} s` + (k.robot.stale ? " (stale)" : ""), k.robot.stale ? "stale" : ""],
      ["joints", r.joint_positions.map((x) => x.toFixed(2)).join(" ") + " rad"],
      ["end effector", vec3(r.ee_position) + " m"], ["gripper", `${Math.round(r.gripper * 100)} % open`],
      ["controller", k.plan ? k.plan.m.controller : "–"], ["speed scale", k.safety ? fmt(k.safety.m.speed_scale, 2) : "–"],
      ["protective stop", r.protective_stop ? `yes: ${r.stop_reason || "held"}` : "no"],
    ]);
  }
  if (k.skeletons.length) {
    rows($("worker"), k.skeletons.map((s) => [`track ${s.m.track}`,
      `${s.m.source}, seen ${fmt(s.age, 2)} s ago` + (s.stale ? " (stale: unknown and close)" : ""), s.stale ? "stale" : ""]));
  }
  if (k.safety) {
    const s = k.safety.m;
    const badge = $("alert"); badge.textContent = s.alert; badge.className = "alert " + s.alert;
    rows($("safety"), [
      ["d_rh", `${fmt(s.d_rh)} m`], ["d_ro", `${fmt(s.d_ro)} m`], ["separation limit", `${fmt(s.separation_limit)} m`],
      ["protective stop", s.protective_stop ? "yes" + ((s.stop_causes || []).length ? ` (${s.stop_causes.join(", ")})` : "") : "no"], ["worker", s.human_stale ? "stale" : "tracked"],
      ["reason", s.reason || "–"],
    ]);
  }
}

function services(alive) {
  const names = ["twin", "perception", "simtwin", "planner", "api"];
  $("services").replaceChildren(...names.map((n) => {
    const b = document.createElement("span");
    b.className = "badge " + (alive.includes(n) ? "on" : "off"); b.textContent = n;
    b.title = alive.includes(n) ? `${n} is up` : `${n} absent (no liveliness token)`;
    return b;
  }));
}

const when = (ns) => new Date(ns / 1e6).toLocaleTimeString();

async function refreshStatus() {
  const r = await api("/api/v1/status");
  if (!r.ok) return;
  $("cell").textContent = r.data.cell;
  services(r.data.services.alive);
  const t = r.data.current_task;
  $("current-task").textContent = t ? `${t.kind} (${t.assignee}, priority ${t.priority}): ${t.state}` +
    (t.stage ? `, stage ${t.stage}` : "") + (r.data.services.planner ? "" : " — no planner running") : "none";
}

async function refreshTasks() {
  const r = await api("/api/v1/tasks?limit=50");
  if (!r.ok) return;
  $("tasks").tBodies[0].replaceChildren(...r.data.tasks.map((t) => {
    const tr = document.createElement("tr"); tr.dataset.id = t.id;
    for (const [v, cls] of [[t.id], [t.kind], [t.assignee], [t.priority], [t.state, "state-" + t.state], [t.stage || "–"]]) {
      const td = document.createElement("td"); td.textContent = v; if (cls) td.className = cls; tr.append(td);
    }
    const td = document.createElement("td");
    if (t.state === "queued" || t.state === "running") {
      const b = document.createElement("button"); b.className = "small"; b.textContent = "cancel";
      b.onclick = async () => { await api(`/api/v1/tasks/${t.id}/cancel`, { method: "POST", auth: true }); refreshTasks(); };
      td.append(b);
    }
    tr.append(td);
    return tr;
  }));
}

async function refreshHistory() {
  const r = await api("/api/v1/history?limit=30");
  if (!r.ok) return;
  $("history").replaceChildren(...r.data.items.map((h) => {
    const li = document.createElement("li"), t = document.createElement("time");
    t.textContent = when(h.t_start_ns);
    li.append(t, `${h.type} ${h.summary}` + (h.duration_s === null ? "" : ` (${h.duration_s.toFixed(1)} s)`));
    return li;
  }));
}

function onAlert(s) {
  const li = document.createElement("li"), t = document.createElement("time"), b = document.createElement("span");
  t.textContent = when(s.t_ns); b.className = "alert " + s.alert; b.textContent = s.alert;
  li.append(t, b, ` d_rh ${fmt(s.d_rh, 2)} m` + (s.protective_stop ? ", protective stop" : "") + (s.human_stale ? ", worker stale" : "")
    + (s.reason ? ` — ${s.reason}` : ""));
  const feed = $("alerts"); feed.prepend(li);
  while (feed.children.length > 100) feed.lastChild.remove();
}

// ---------------------------------------------------------------- form --
function initForm() {
  const form = $("task-form"), msg = $("form-msg");
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    const f = new FormData(form), target = {};
    const xyz = ["tx", "ty", "tz"].map((n) => f.get(n)).filter((v) => v !== "");
    if (xyz.length === 3) target.position = xyz.map(Number);
    else if (xyz.length) { msg.className = "error"; msg.textContent = "give all of x, y, z or none"; return; }
    if (f.get("object")) target.object = f.get("object").trim();
    const body = { kind: f.get("kind"), assignee: f.get("assignee"), priority: Number(f.get("priority") || 0), target };
    const r = await api("/api/v1/tasks", { method: "POST", auth: true, body: JSON.stringify(body) });
    if (r.status === 201) { msg.className = "ok"; msg.textContent = `assigned ${r.data.id} (${r.data.state})`; refreshTasks(); }
    else if (r.status === 401 || r.status === 403) { msg.className = "error"; msg.textContent = "needs the API token (top right)"; }
    else { msg.className = "error"; msg.textContent = (r.data && r.data.detail) || `error ${r.status}`; }
  });
}

// --------------------------------------------------------------- start --
function start() {
  initToken();
  initForm();
  connect("/ws/twin?rate=20", (snap) => { state.snap = snap; state.dirty = true; services(snap.alive || []); },
    (up) => { const l = $("link"); l.className = "badge " + (up ? "on" : "off"); l.textContent = up ? "live" : "offline"; });
  connect("/ws/alerts", onAlert);
  new ResizeObserver(() => { state.dirty = true; }).observe(document.querySelector(".views"));
  refreshStatus(); refreshTasks(); refreshHistory();
  setInterval(refreshStatus, 1000); setInterval(refreshTasks, 1000); setInterval(refreshHistory, 5000);
  requestAnimationFrame(render);
}
document.addEventListener("DOMContentLoaded", start);
