// Operator console: polls /api/state (~5 Hz), refreshes the camera frame as fast as it
// loads (capped ~10 Hz), and sends the four control commands with the operator token.
// Plain JS, no build step. The token lives in sessionStorage only (gone when the tab
// closes) and is only ever sent in the Authorization header. Served off loopback, the
// state and the frame need the token too: the page then asks for it before it shows
// anything, and fetches frames with the header (an <img src> cannot send one).
"use strict";

const STATE_PERIOD_MS = 200;
const FRAME_PERIOD_MS = 100;
const STALE_TICK_S = 0.5; // controller considered stalled past this tick age
const TOKEN_KEY = "escort-robot.operator-token";

// Which modes each button makes sense in (the state machine ignores the rest anyway).
const ENABLED_IN = {
  start: ["idle", "arrived"],
  cancel: ["acquiring", "escorting", "slowing", "halted", "arrived"],
  acknowledge: ["halted", "terminated", "fault"],
  reset: ["terminated", "arrived", "fault"],
};

const $ = (id) => document.getElementById(id);
let token = sessionStorage.getItem(TOKEN_KEY);
let last = null; // newest /api/state document
let sending = false;
let flashTimer = 0;

function fmt(value, digits, signed) {
  if (value === null || value === undefined) return "—";
  const s = value.toFixed(digits);
  return signed && value >= 0 ? "+" + s : s;
}

function wallTime(stampS) {
  // Server stamps are on the controller's monotonic clock: place them relative to now.
  if (!last || last.now_s === null || stampS === null) return "";
  const t = new Date(Date.now() - (last.now_s - stampS) * 1000);
  return t.toLocaleTimeString([], { hour12: false });
}

function flash(text, kind) {
  const el = $("flash");
  el.textContent = text;
  el.dataset.kind = kind || "info";
  clearTimeout(flashTimer);
  flashTimer = setTimeout(() => { el.innerHTML = "&nbsp;"; el.dataset.kind = ""; }, 5000);
}

// ---------------------------------------------------------------- state -> page

function renderLink(ok, s) {
  const link = $("link");
  if (!ok) {
    link.dataset.state = "down";
    $("link-text").textContent = "No connection to the robot";
  } else if (s.tick_age_s === null || s.tick_age_s > STALE_TICK_S) {
    link.dataset.state = "stale";
    $("link-text").textContent = s.tick_age_s === null
      ? "Controller not ticking yet" : `Controller silent ${fmt(s.tick_age_s, 1)} s`;
  } else {
    link.dataset.state = "live";
    $("link-text").textContent = `Live · ${s.counters.ticks} ticks`;
  }
}

function renderMode(s) {
  document.body.dataset.mode = s.mode;
  $("mode").dataset.mode = s.mode;
  $("mode").dataset.emergency = s.emergency ? "yes" : "no";
  $("mode-text").textContent = s.mode.toUpperCase();
  $("reason").textContent = s.reason || "—";
  const alert = $("alert");
  if (s.alert) {
    alert.hidden = false;
    alert.dataset.kind = s.alert.kind;
    $("alert-kind").textContent = s.alert.kind;
    $("alert-text").textContent = s.alert.text;
  } else {
    alert.hidden = true;
  }
}

function renderReadouts(s) {
  const e = s.escortee;
  const seen = e && e.seen;
  $("gap").textContent = seen ? fmt(e.gap_m, 2) : "—";
  $("gap-detail").textContent = seen
    ? `±${fmt(e.gap_sigma_m, 2)} m · ${fmt(e.gap_rate_mps, 2, true)} m/s` : "\u00a0";
  const sp = s.speed;
  $("speed").textContent = sp ? fmt(sp.commanded_mps, 2) : "—";
  $("speed-detail").textContent = sp
    ? `target ${fmt(sp.target_mps, 2)} · measured ${fmt(sp.measured_mps, 2)}` : "\u00a0";
  const seenEl = $("seen");
  seenEl.textContent = !s.reference_captured ? "No reference" : seen ? "Seen" : "Not seen";
  seenEl.dataset.seen = !s.reference_captured ? "none" : seen ? "yes" : "no";
  $("seen-detail").textContent = e
    ? `conf ${fmt(e.confidence, 2)} · bearing ${fmt(e.bearing_deg, 0, true)}°` : "\u00a0";
  $("action").textContent = seen ? e.action : "—";
  $("action").dataset.action = seen ? e.action : "";
  $("action-detail").textContent = seen && e.measurement_age_s !== null
    ? `measured ${fmt(e.measurement_age_s * 1000, 0)} ms ago` : "\u00a0";
  for (const name of ["following", "lagging", "stopping"]) {
    const p = seen ? e.action_probs[name] : null;
    $("p-" + name).style.width = p === null ? "0%" : `${(p * 100).toFixed(1)}%`;
    $("v-" + name).textContent = p === null ? "—" : `${Math.round(p * 100)}%`;
    $("p-" + name).parentElement.parentElement.dataset.current =
      seen && e.action === name ? "yes" : "no";
  }
  $("people").textContent = s.people === null ? "–" : `${s.people} people in view`;
}

function renderControls(s) {
  const unlocked = Boolean(token) && s.controls_enabled;
  for (const [cmd, modes] of Object.entries(ENABLED_IN)) {
    let ok = unlocked && !sending && modes.includes(s.mode);
    if (cmd === "acknowledge") ok = unlocked && !sending && (Boolean(s.alert) || modes.includes(s.mode));
    $("btn-" + cmd).disabled = !ok;
  }
  const label = $("token-label");
  const form = $("token-form");
  if (!s.controls_enabled) {
    form.dataset.state = "disabled";
    label.textContent = "Control disabled (no token configured)";
  } else if (token) {
    form.dataset.state = "unlocked";
    label.textContent = "Controls unlocked";
  } else {
    form.dataset.state = "locked";
    label.textContent = "Controls locked";
  }
  $("token-input").hidden = Boolean(token) || !s.controls_enabled;
  $("token-button").textContent = token ? "Lock" : "Unlock";
  $("token-button").disabled = !s.controls_enabled;
}

function renderEvents(s) {
  const list = $("events");
  const key = s.events.map((e) => `${e.stamp_s}|${e.kind}|${e.text}`).join("\n");
  if (list.dataset.key === key) return; // unchanged: keep the DOM (and the scroll) still
  list.dataset.key = key;
  list.replaceChildren();
  if (!s.events.length) {
    const li = document.createElement("li");
    li.className = "empty";
    li.textContent = "Nothing yet";
    list.append(li);
  }
  for (const e of s.events) {
    const li = document.createElement("li");
    li.dataset.kind = e.kind;
    const time = document.createElement("time");
    time.textContent = wallTime(e.stamp_s);
    const kind = document.createElement("span");
    kind.className = "kind";
    kind.textContent = e.kind;
    const text = document.createElement("span");
    text.className = "text";
    text.textContent = e.text;
    li.append(time, kind, text);
    list.append(li);
  }
  const c = s.counters;
  $("counters").textContent =
    `${c.prompts} prompts · ${c.faults_logged} faults · ${c.observations_rejected}/${c.observations} observations rejected`;
}

function authHeaders() {
  return token ? { Authorization: `Bearer ${token}` } : {};
}

function renderNeedsToken() {
  // Off loopback without (the right) token: nothing of the robot is shown.
  const link = $("link");
  link.dataset.state = "stale";
  $("link-text").textContent = "Enter the operator token to view the robot";
  const form = $("token-form");
  form.dataset.state = "locked";
  $("token-label").textContent = "Token needed to view";
  $("token-input").hidden = false;
  $("token-button").textContent = "Unlock";
  $("token-button").disabled = false;
}

async function pollState() {
  try {
    const r = await fetch("/api/state", { cache: "no-store", headers: authHeaders() });
    if (r.status === 401 || r.status === 403) {
      if (token) lock(); // a token the server no longer takes
      last = null;
      renderNeedsToken();
      return;
    }
    if (!r.ok) throw new Error(`state: HTTP ${r.status}`);
    last = await r.json();
    renderLink(true, last);
    renderMode(last);
    renderReadouts(last);
    renderControls(last);
    renderEvents(last);
  } catch (err) {
    renderLink(false, null);
  } finally {
    setTimeout(pollState, STATE_PERIOD_MS);
  }
}

// ----------------------------------------------------------------------- frame

function startFrames() {
  const img = $("frame");
  let url = null; // the object URL on show, revoked when the next one replaces it
  const next = (delay) => setTimeout(loadFrame, delay);
  async function loadFrame() {
    try {
      const r = await fetch("/api/frame.jpg", { cache: "no-store", headers: authHeaders() });
      if (!r.ok) throw new Error(`frame: HTTP ${r.status}`);
      const blob = await r.blob();
      const previous = url;
      url = URL.createObjectURL(blob);
      img.src = url;
      if (previous) URL.revokeObjectURL(previous);
      document.body.dataset.frame = "live";
      next(FRAME_PERIOD_MS);
    } catch (err) {
      document.body.dataset.frame = "missing";
      next(5 * FRAME_PERIOD_MS);
    }
  }
  next(0);
}

// --------------------------------------------------------------------- control

async function post(path) {
  const r = await fetch(path, {
    method: "POST",
    headers: { Authorization: `Bearer ${token}` },
    cache: "no-store",
  });
  let body = {};
  try { body = await r.json(); } catch (err) { /* 204 or a proxy's HTML page */ }
  return { status: r.status, ok: r.ok, error: body.error || `HTTP ${r.status}` };
}

async function send(command) {
  if (!token) { flash("Enter the operator token first", "error"); return; }
  sending = true;
  if (last) renderControls(last);
  try {
    const r = await post(`/api/${command}`);
    if (r.ok) {
      flash(`${command} sent`, "ok");
    } else {
      if (r.status === 401 || r.status === 403) lock();
      flash(`${command} refused: ${r.error}`, "error");
    }
  } catch (err) {
    flash(`${command} failed: no connection to the robot`, "error");
  } finally {
    sending = false;
    if (last) renderControls(last);
  }
}

function lock() {
  token = null;
  sessionStorage.removeItem(TOKEN_KEY);
  if (last) renderControls(last);
}

async function unlock(candidate) {
  token = candidate;
  try {
    const r = await post("/api/auth");
    if (!r.ok) { lock(); flash(`Token refused: ${r.error}`, "error"); return; }
    sessionStorage.setItem(TOKEN_KEY, candidate);
    flash("Controls unlocked", "ok");
  } catch (err) {
    token = null;
    flash("Cannot check the token: no connection to the robot", "error");
  }
  if (last) renderControls(last);
}

function wire() {
  $("token-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    if (token) { lock(); flash("Controls locked", "info"); return; }
    const input = $("token-input");
    const candidate = input.value.trim();
    input.value = "";
    if (candidate) unlock(candidate);
  });
  for (const btn of document.querySelectorAll("button[data-command]")) {
    btn.addEventListener("click", () => send(btn.dataset.command));
  }
}

wire();
startFrames();
pollState();
