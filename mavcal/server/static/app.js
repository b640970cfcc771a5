// The station dashboard: a page over mavcal's HTTP API (mavcal/server/api.py), nothing fetched from elsewhere.
// The token is asked once and kept in sessionStorage; every call sends it as a bearer token. A job's progress
// comes from its server-sent events, read with fetch (EventSource cannot send the token).
"use strict";

const TOKEN_KEY = "mavcal-token";
const REFRESH_MS = 3000;
const following = new Map(); // job id -> its progress cell's text, updated from the event stream
let shownBoard = null;

const $ = (selector) => document.querySelector(selector);

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key === "onclick") node.addEventListener("click", value);
    else node.setAttribute(key, value);
  }
  node.append(...children.filter((c) => c !== null && c !== undefined));
  return node;
}

// uids are 64-bit: kept as the exact decimal text rather than rounded to a double
function parseJSON(text) {
  return JSON.parse(text, (key, value, context) =>
    typeof value === "number" && !Number.isSafeInteger(value) && context && /^\d+$/.test(context.source)
      ? context.source : value);
}

async function api(path, options = {}) {
  const headers = { Authorization: `Bearer ${sessionStorage.getItem(TOKEN_KEY)}`, ...(options.headers || {}) };
  const response = await fetch(path, { ...options, headers });
  if (response.status === 401) {
    showLogin("The token was refused: type it again.");
    throw new Error("token refused");
  }
  if (!response.ok) {
    const body = await response.text();
    let detail = body;
    try { detail = parseJSON(body).detail; } catch { /* not JSON: keep the text */ }
    throw new Error(typeof detail === "string" ? detail : JSON.stringify(detail));
  }
  return response;
}

const getJSON = async (path) => parseJSON(await (await api(path)).text());

function status(text, isError = false) {
  const node = $("#status");
  node.textContent = text;
  node.className = isError ? "error" : "";
}

function showLogin(message) {
  $("#login").hidden = false;
  $("#station").hidden = true;
  $("#forget").hidden = true;
  status(message || "");
}

// -- rigs and jobs ------------------------------------------------------------------------------------------

async function refresh() {
  try {
    const [rigs, jobs] = await Promise.all([getJSON("/rigs"), getJSON("/jobs")]);
    renderRigs(rigs);
    renderJobs(jobs);
    const boards = await getJSON("/fcs");
    renderBoards(boards);
    status(`updated ${new Date().toLocaleTimeString()}`);
  } catch (error) {
    if (error.message !== "token refused") status(`cannot reach the station: ${error.message}`, true);
  }
}

function renderRigs(rigs) {
  const body = $("#rigs tbody");
  body.replaceChildren(...rigs.map((rig) => el("tr", {},
    el("td", {}, rig.name), el("td", {}, rig.fc), el("td", {}, rig.port || ""),
    el("td", { class: rig.job ? "busy" : "idle" }, rig.job ? `busy: job ${rig.job}` : "idle"))));
  if (!rigs.length) body.append(el("tr", {}, el("td", { colspan: 4 }, "no rigs: start `mavcal serve --manifest ...`")));
  const select = $("#start select[name=rig]");
  const chosen = select.value;
  select.replaceChildren(...rigs.map((rig) => el("option", { value: rig.name }, rig.name)));
  if (rigs.some((rig) => rig.name === chosen)) select.value = chosen;
}

function describe(event) {
  if (!event) return "waiting";
  const parts = [event.phase];
  if (event.segments) parts.push(`segment ${event.segment} of ${event.segments}`);
  if (event.step) parts.push(event.step);
  if (event.samples) parts.push(`${event.samples} samples`);
  if (event.rig_time_left !== undefined) parts.push(`rig time left ${Number(event.rig_time_left).toFixed(0)} s`);
  if (event.waited_s !== undefined) parts.push(`settling ${event.waited_s} s`);
  return parts.join(" · ");
}

function renderJobs(jobs) {
  const body = $("#jobs tbody");
  body.replaceChildren(...jobs.map((job) => {
    const progress = el("td", { class: "progress", "data-job": job.id });
    const segments = job.last_event && job.last_event.segments;
    if (segments) progress.append(el("progress", { max: segments, value: job.last_event.segment }));
    progress.append(el("span", {}, following.get(job.id) || (job.error ? job.error : describe(job.last_event))));
    const cancel = job.status === "running" || job.status === "queued"
      ? el("button", { type: "button", onclick: () => cancelJob(job.id) }, "cancel") : null;
    return el("tr", {}, el("td", {}, job.id), el("td", {}, job.rig), el("td", { class: job.status }, job.status),
      progress, el("td", {}, job.session_id === null ? "" : String(job.session_id)), el("td", {}, cancel));
  }));
  if (!jobs.length) body.append(el("tr", {}, el("td", { colspan: 6 }, "no jobs since the station started")));
  for (const job of jobs) if (!job.status.match(/done|failed|cancelled/) && !following.has(job.id)) follow(job.id);
}

async function follow(jobId) {
  following.set(jobId, "connecting to the job's events");
  const show = (text, event) => {
    following.set(jobId, text);
    const cell = document.querySelector(`td.progress[data-job="${jobId}"]`);
    if (!cell) return;
    const bar = event && event.segments ? el("progress", { max: event.segments, value: event.segment }) : null;
    cell.replaceChildren(...[bar, el("span", {}, text)].filter(Boolean));
  };
  try {
    const response = await api(`/jobs/${jobId}/events`);
    const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
    let buffer = "";
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      buffer += value;
      let end;
      while ((end = buffer.search(/\r?\n\r?\n/)) >= 0) {
        const block = buffer.slice(0, end);
        buffer = buffer.slice(end).replace(/^\r?\n\r?\n/, "");
        const kind = (block.match(/^event: ?(.*)$/m) || [])[1] || "message";
        const data = block.split(/\r?\n/).filter((l) => l.startsWith("data:")).map((l) => l.replace(/^data: ?/, ""));
        if (!data.length) continue;
        const payload = parseJSON(data.join("\n"));
        if (kind === "progress") show(describe(payload), payload);
        if (kind === "end") show(`ended: ${payload.status}${payload.error ? ` (${payload.error})` : ""}`);
      }
    }
  } catch (error) {
    show(`events lost: ${error.message}`);
  } finally {
    following.delete(jobId);
    refresh();
  }
}

async function cancelJob(jobId) {
  try { await api(`/jobs/${jobId}/cancel`, { method: "POST" }); } catch (error) { status(error.message, true); }
  refresh();
}

async function startJob(event) {
  event.preventDefault();
  const form = new FormData(event.target);
  const body = { rig: form.get("rig"), plan: form.get("plan"), upload: form.get("upload") === "on" };
  if (form.get("vehicle")) body.vehicle = form.get("vehicle");
  if (form.get("field_intensity")) body.field_intensity = Number(form.get("field_intensity"));
  const uid = form.get("expected_uid").trim();
  if (uid) body.expected_uid = uid.match(/^0x/i) ? BigInt(uid).toString() : uid; // text: exact for 64 bits
  $("#start-error").textContent = "";
  try {
    const job = parseJSON(await (await api("/jobs", {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
    })).text());
    follow(job.id);
  } catch (error) {
    $("#start-error").textContent = error.message;
  }
  refresh();
}

// -- boards, their history and drift ------------------------------------------------------------------------

function renderBoards(boards) {
  const body = $("#boards tbody");
  body.replaceChildren(...boards.map((fc) => el("tr", { "data-uid": fc.uid },
    el("td", {}, `0x${BigInt(fc.uid).toString(16)}`), el("td", {}, fc.autopilot || ""), el("td", {}, fc.board || ""),
    el("td", {}, fc.firmware_version || ""), el("td", {}, String(fc.sessions)), el("td", {}, fc.last_seen || ""),
    el("td", {}, el("button", { type: "button", onclick: () => showBoard(fc) }, "history")))));
  if (!boards.length) body.append(el("tr", {}, el("td", { colspan: 7 }, "no boards calibrated yet")));
}

async function showBoard(fc) {
  shownBoard = fc.uid;
  const history = await getJSON(`/fcs/${fc.uid}`);
  const good = history.sessions.filter((s) => s.ok);
  const full = await Promise.all(good.map((s) => getJSON(`/sessions/${s.id}`)));
  if (shownBoard !== fc.uid) return; // another board was chosen meanwhile
  $("#board").hidden = false;
  $("#board-title").textContent =
    `0x${BigInt(fc.uid).toString(16)} (${fc.autopilot || "?"}, ${fc.board || "?"}): ` +
    `${history.sessions.length} session${history.sessions.length === 1 ? "" : "s"}`;
  $("#drift").replaceChildren(driftChart(full, history.drift));
  const moved = history.drift.filter((d) => d.exceeds);
  $("#drift-note").textContent = good.length < 2
    ? "Drift: fewer than two good calibrations."
    : `Each sensor's offsets b since its first calibration, ±1σ; ${moved.length} of ${history.drift.length} ` +
      "element moves exceed 3 combined sigma (red)" +
      (moved.length ? `: ${moved.map((d) => `${d.sensor} ${d.element} ${d.from_session}→${d.to_session}`).join(", ")}` : "");
  $("#sessions tbody").replaceChildren(...history.sessions.map((s) => el("tr", {},
    el("td", {}, String(s.id)), el("td", {}, s.started_at || ""), el("td", {}, s.vehicle || ""), el("td", {}, s.rig || ""),
    el("td", {}, yesNo(s.ok)), el("td", {}, yesNo(s.verification_passed)), el("td", {}, s.error || ""),
    el("td", { class: "files" }, ...downloads(s)))));
}

const yesNo = (value) => (value === true ? "yes" : value === false ? "no" : "");

function downloads(session) {
  if (!session.bundle) return ["no bundle"];
  const button = (label, path, name) => el("button", { type: "button", onclick: () => download(path, name) }, label);
  return [
    el("button", { type: "button", onclick: () => openReport(session.id) }, "report"),
    button("bundle", `/sessions/${session.id}/bundle`, `session-${session.id}.zip`),
    button(".param", `/sessions/${session.id}/params?format=param`, `session-${session.id}.param`),
    button(".params", `/sessions/${session.id}/params?format=params`, `session-${session.id}.params`),
    button("backup", `/sessions/${session.id}/params?format=backup`, `session-${session.id}-backup.params`),
  ];
}

async function download(path, name) {
  try {
    const blob = await (await api(path)).blob();
    const url = URL.createObjectURL(blob);
    el("a", { href: url, download: name }).click();
    setTimeout(() => URL.revokeObjectURL(url), 60000);
  } catch (error) {
    status(`${name}: ${error.message}`, true);
  }
}

async function openReport(sessionId) {
  const tab = window.open("", "_blank"); // opened now, while the click still counts as the user's
  try {
    const blob = await (await api(`/sessions/${sessionId}/report`)).blob();
    tab.location = URL.createObjectURL(new Blob([blob], { type: "text/html" }));
  } catch (error) {
    tab.close();
    status(`report of session ${sessionId}: ${error.message}`, true);
  }
}

// One small chart per sensor: each offset b[i] minus its first calibration's, with ±1σ bars, per session;
// a move the store flags (beyond 3 combined sigma) drawn as a larger red dot.
const UNITS = { acc: "m/s²", gyro: "rad/s", mag: "gauss" };
const AXIS_COLORS = ["#d62728", "#1f77b4", "#2ca02c"];

function svg(tag, attrs, text) {
  const node = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [key, value] of Object.entries(attrs)) node.setAttribute(key, value);
  if (text !== undefined) node.textContent = text;
  return node;
}

function driftChart(sessions, drift) {
  const box = el("div", { class: "drift-charts" });
  if (sessions.length < 2) return box;
  const sensors = [...new Set(sessions.flatMap((s) => Object.keys(s.calibration.sensors || {})))].sort();
  for (const sensor of sensors) box.append(sensorDrift(sensor, sessions.filter((s) => s.calibration.sensors[sensor]), drift));
  return box;
}

function sensorDrift(sensor, rows, drift) {
  const width = 280, height = 170, left = 56, top = 22, plotW = width - left - 10, plotH = height - top - 34;
  const root = svg("svg", { class: "drift-chart", "data-sensor": sensor, width, height, viewBox: `0 0 ${width} ${height}` });
  const first = rows[0].calibration.sensors[sensor].b;
  const points = rows.map((s) => {
    const fit = s.calibration.sensors[sensor];
    return fit.b.map((b, i) => ({ d: b - first[i], sigma: fit.sigma_b ? fit.sigma_b[i] : 0 }));
  });
  const extent = Math.max(1e-12, ...points.flat().map((p) => Math.abs(p.d) + p.sigma)) * 1.1;
  const sx = (k) => left + (rows.length === 1 ? plotW / 2 : (k / (rows.length - 1)) * plotW);
  const sy = (v) => top + plotH / 2 - (v / extent) * (plotH / 2);
  const unit = UNITS[sensor.replace(/\d+$/, "")] || "";
  root.append(svg("rect", { x: left, y: top, width: plotW, height: plotH, fill: "none", stroke: "#999" }));
  root.append(svg("line", { x1: left, x2: left + plotW, y1: sy(0), y2: sy(0), stroke: "#ccc" }));
  root.append(svg("text", { x: left + plotW / 2, y: 14, "text-anchor": "middle", class: "title" },
    `${sensor}: offsets b since #${rows[0].id} (${unit})`));
  for (const v of [extent / 1.1, 0, -extent / 1.1]) {
    root.append(svg("text", { x: left - 4, y: sy(v) + 4, "text-anchor": "end" }, v === 0 ? "0" : v.toPrecision(2)));
  }
  rows.forEach((s, k) => root.append(svg("text", { x: sx(k), y: top + plotH + 14, "text-anchor": "middle" }, `#${s.id}`)));
  root.append(svg("text", { x: left + plotW / 2, y: height - 4, "text-anchor": "middle" }, "session: x red, y blue, z green"));
  for (let i = 0; i < 3; i++) {
    const line = points.map((p, k) => `${sx(k).toFixed(1)},${sy(p[i].d).toFixed(1)}`).join(" ");
    root.append(svg("polyline", { points: line, fill: "none", stroke: AXIS_COLORS[i] }));
    points.forEach((p, k) => {
      const flagged = k > 0 && drift.some((d) => d.sensor === sensor && d.element === `b[${i}]` && d.exceeds &&
        d.to_session === rows[k].id);
      root.append(svg("line", { x1: sx(k), x2: sx(k), y1: sy(p[i].d - p[i].sigma), y2: sy(p[i].d + p[i].sigma),
        stroke: AXIS_COLORS[i] }));
      root.append(svg("circle", { cx: sx(k), cy: sy(p[i].d), r: flagged ? 5 : 2.5,
        fill: flagged ? "#b00" : AXIS_COLORS[i], class: flagged ? "flagged" : "" }));
    });
  }
  return root;
}

// -- start ----------------------------------------------------------------------------------------------------

function openStation() {
  $("#login").hidden = true;
  $("#station").hidden = false;
  $("#forget").hidden = false;
  refresh();
}

document.addEventListener("DOMContentLoaded", () => {
  $("#login").addEventListener("submit", (event) => {
    event.preventDefault();
    sessionStorage.setItem(TOKEN_KEY, $("#token").value.trim());
    openStation();
  });
  $("#forget").addEventListener("click", () => { sessionStorage.removeItem(TOKEN_KEY); showLogin(""); });
  $("#start").addEventListener("submit", startJob);
  if (sessionStorage.getItem(TOKEN_KEY)) openStation(); else showLogin("");
  setInterval(() => { if (!$("#station").hidden) refresh(); }, REFRESH_MS);
});
