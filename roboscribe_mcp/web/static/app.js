// The page: one run at a time on screen, its state pushed by the server (server-sent events), never reloaded.
"use strict";
const $ = (id) => document.getElementById(id);
let source = null, current = null, shownPlan = "", showDiff = false;

async function api(path, body) {
  const init = body === undefined ? {} : {method: "POST", headers: {"content-type": "application/json"}, body: JSON.stringify(body)};
  const response = await fetch(path, init);
  let data = {};
  try { data = await response.json(); } catch (e) { data = {error: `HTTP ${response.status}`}; }
  return {ok: response.ok, status: response.status, data};
}

async function loadRuns() {
  const {data} = await api("/api/runs");
  const robot = $("robot");
  if (!robot.options.length) for (const name of data.robots || []) robot.add(new Option(name, name));
  const list = $("runs-list");
  list.replaceChildren(...(data.runs || []).map((run) => {
    const li = document.createElement("li");
    li.dataset.name = run.name;
    li.textContent = run.task;
    const small = document.createElement("small");
    const success = run.verified_success == null ? "" : `, verified ${run.verified_success.toFixed(2)}`;
    small.textContent = `${run.name}: ${run.outcome}${success}`;
    li.append(small);
    li.onclick = () => openRun(run.name);
    return li;
  }));
  return data;
}

function openRun(name) {
  if (source) source.close();
  location.hash = "run=" + encodeURIComponent(name);
  shownPlan = "";
  source = new EventSource(`/api/runs/${encodeURIComponent(name)}/events`);
  source.addEventListener("state", (event) => render(JSON.parse(event.data)));
  source.onerror = () => { if (current && !["running", "starting"].includes(current.status)) source.close(); };
}

function text(id, value) { $(id).textContent = value; }

function render(s) {
  const before = current;
  current = s;
  if (before && before.name === s.name && before.status !== s.status) loadRuns();  // the list shows each run's outcome
  text("run-name", s.name);
  const waiting = s.reviewing || s.question;
  text("status", waiting ? "waiting for you" : s.status);
  $("status").className = "pill " + (waiting ? "waiting" : s.status);
  text("stage", s.finished ? "finished" : s.stage);
  text("iteration", String(s.iterations.length));
  const best = s.iterations.reduce((b, it) => (b && b.success_rate >= it.success_rate ? b : it), null);
  text("best", best ? `${best.success_rate.toFixed(2)} (#${best.number})` : "-");
  text("tokens", `${s.tokens_in} in / ${s.tokens_out} out`);
  text("cost", s.cost_usd == null ? "unknown" : `$${s.cost_usd.toFixed(4)}`);
  const submitted = s.submission ? `; submitted ${s.submission.path} (verified success ${s.submission.success_rate.toFixed(2)})` : "";
  text("run-message", s.error ? `The run failed: ${s.error}` : (s.finished ? `Finished: ${s.finished}${submitted}` : ""));
  $("run-message").className = s.error ? "error" : "note";
  $("question-box").hidden = !s.question;
  text("question", s.question || "");
  renderPlan(s);
  renderChart(s);
  renderEpisodes(s, before);
  const last = s.iterations[s.iterations.length - 1];
  text("diag-iteration", last ? `(iteration ${last.number}, success ${last.success_rate.toFixed(2)})` : "");
  text("diagnosis", last ? last.diagnosis : "no iteration yet");
  $("sheet").hidden = !last;
  if (last && (!before || !before.iterations.length || before.iterations[before.iterations.length - 1].run_id !== last.run_id)) {
    $("sheet").src = `/api/runs/${encodeURIComponent(s.name)}/sheet/${last.run_id}/${firstFailed(last)}`;
  }
  text("code", s.code || "no policy yet");
  text("diff", last ? (last.diff || (s.iterations.length > 1 ? "(no change)" : "the first iteration: no previous one")) : "");
  $("code").hidden = showDiff; $("diff").hidden = !showDiff;
  $("show-code").classList.toggle("active", !showDiff); $("show-diff").classList.toggle("active", showDiff);
  text("feedback-note", s.queued_feedback.length ? `waiting for the model's next turn: ${s.queued_feedback.join(" | ")}` : "");
  const log = $("log");
  const atBottom = log.scrollTop + log.clientHeight >= log.scrollHeight - 4;
  log.replaceChildren(...s.log.map((e) => {
    const li = document.createElement("li");
    li.className = e.who;
    li.textContent = `[${e.stage}] ${e.who}${e.calls ? " → " + e.calls : ""}: ${e.text}`;
    return li;
  }));
  if (atBottom) log.scrollTop = log.scrollHeight;
}

function firstFailed(it) {
  const failed = it.episodes.find((e) => !e.success);
  return failed ? failed.index : 0;
}

const PLAN_FIELDS = ["name", "goal", "strategy", "exit_condition"];

function renderPlan(s) {
  $("plan-box").hidden = !s.plan;
  if (!s.plan) return;
  text("plan-state", s.plan_approved ? `(approved): ${s.plan.phases.map((p) => p.name).join(" → ")}` :
                    (s.reviewing ? "(drafted: review it)" : "(drafting)"));
  $("plan-box").classList.toggle("approved", s.plan_approved);
  for (const id of ["approve", "regenerate", "regen-comment"]) $(id).disabled = !s.reviewing;
  const key = JSON.stringify(s.plan);
  if (key === shownPlan) return;  // keep the user's edits in place until the plan itself changes
  shownPlan = key;
  $("plan-table").tBodies[0].replaceChildren(...s.plan.phases.map((phase, i) => {
    const tr = document.createElement("tr");
    const num = document.createElement("td");
    num.textContent = String(i + 1);
    tr.append(num);
    for (const f of PLAN_FIELDS) {
      const td = document.createElement("td");
      const input = document.createElement(f === "name" ? "input" : "textarea");
      input.value = phase[f];
      input.dataset.field = `phases.${i}.${f}`;
      if (f !== "name") input.rows = 2;
      td.append(input);
      tr.append(td);
    }
    return tr;
  }));
  $("plan-notes").value = s.plan.notes || "";
  clearFieldErrors();
}

function clearFieldErrors() {
  for (const el of document.querySelectorAll(".invalid")) el.classList.remove("invalid");
  for (const el of document.querySelectorAll(".field-error")) el.remove();
  text("plan-error", "");
}

function showFieldErrors(fields) {
  for (const f of fields) {
    const input = document.querySelector(`[data-field="${f.field}"]`);
    if (!input) continue;
    input.classList.add("invalid");
    input.title = f.message;
    const note = document.createElement("div");
    note.className = "field-error";
    note.textContent = f.message;
    input.after(note);
  }
}

function tablePlan() {
  const phases = [...$("plan-table").tBodies[0].rows].map((tr) => {
    const phase = {};
    for (const input of tr.querySelectorAll("[data-field]")) phase[input.dataset.field.split(".")[2]] = input.value;
    return phase;
  });
  return {task: current.plan.task, env: current.plan.env, phases, notes: $("plan-notes").value};
}

async function verdict(body) {
  clearFieldErrors();
  const {ok, data} = await api(`/api/runs/${encodeURIComponent(current.name)}/plan`, body);
  if (!ok) { text("plan-error", data.error); showFieldErrors(data.fields || []); }
}

function renderChart(s) {
  // Drawn in the element's own pixels, so the labels are not stretched.
  const svg = $("chart"), W = svg.clientWidth || 600, H = svg.clientHeight || 400, L = 44, R = 16, T = 14, B = 34;
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  const n = s.iterations.length;
  const x = (i) => L + (n <= 1 ? (W - L - R) / 2 : (i * (W - L - R)) / (n - 1));
  const y = (v) => T + (1 - v) * (H - T - B);
  let out = `<line class="chart-axis" x1="${L}" y1="${y(0)}" x2="${W - R}" y2="${y(0)}"/>` +
            `<line class="chart-axis" x1="${L}" y1="${y(0)}" x2="${L}" y2="${y(1)}"/>`;
  for (const v of [0, 0.5, 1]) out += `<text class="chart-label" x="6" y="${y(v) + 4}">${v.toFixed(1)}</text>`;
  out += `<line class="chart-threshold" x1="${L}" y1="${y(s.threshold)}" x2="${W - R}" y2="${y(s.threshold)}"/>` +
         `<text class="chart-label" x="${W - R - 110}" y="${y(s.threshold) - 6}">threshold ${s.threshold}</text>`;
  if (n) out += `<polyline class="chart-line" points="${s.iterations.map((it, i) => `${x(i)},${y(it.success_rate)}`).join(" ")}"/>`;
  s.iterations.forEach((it, i) => {
    out += `<circle class="chart-point" data-rate="${it.success_rate}" cx="${x(i)}" cy="${y(it.success_rate)}" r="6"/>` +
           `<text class="chart-label" x="${x(i) - 6}" y="${H - 12}">${it.number}</text>`;
  });
  if (!n) out += `<text class="chart-label" x="${W / 2 - 60}" y="${H / 2}">no iteration yet</text>`;
  svg.innerHTML = out;
}

function renderEpisodes(s, before) {
  const select = $("episode");
  const chosen = select.value;
  const options = [];
  for (const it of [...s.iterations].reverse()) {
    for (const e of it.episodes) {
      const label = `iteration ${it.number}, episode ${e.index} (seed ${e.seed}): ${e.success ? "success" : e.outcome}`;
      options.push(new Option(label, `${it.run_id}/${e.index}`));
    }
  }
  if (before && JSON.stringify(before.iterations.map((i) => i.episodes)) === JSON.stringify(s.iterations.map((i) => i.episodes))) return;
  select.replaceChildren(...options);
  if (options.some((o) => o.value === chosen)) select.value = chosen;
}

function playChosen() {
  if (!current || !$("episode").value) return;
  const [runId, episode] = $("episode").value.split("/");
  const video = $("video");
  text("video-note", "rendering the episode…");
  video.onloadeddata = () => text("video-note", "");
  video.onerror = () => text("video-note", "the video could not be rendered");
  video.src = `/api/runs/${encodeURIComponent(current.name)}/video/${runId}/${episode}`;
  video.play().catch(() => {});
}

async function startRun(event) {
  event.preventDefault();
  text("start-error", "");
  for (const el of $("start-form").querySelectorAll(".invalid")) el.classList.remove("invalid");
  const form = Object.fromEntries(new FormData($("start-form")));
  form.threshold = Number(form.threshold);
  const {ok, data} = await api("/api/runs", form);
  if (!ok) {
    text("start-error", data.fields ? data.fields.map((f) => `${f.field}: ${f.message}`).join("; ") : data.error);
    for (const f of data.fields || []) { const el = $("start-form").elements[f.field]; if (el) el.classList.add("invalid"); }
    return;
  }
  await loadRuns();
  openRun(data.name);
}

async function sendFeedback() {
  const said = $("feedback-text").value.trim();
  if (!current || !said) return;
  const {ok, data} = await api(`/api/runs/${encodeURIComponent(current.name)}/feedback`, {text: said});
  text("feedback-note", ok ? `sent "${said}": ${data.note}` : data.error);
  if (ok) $("feedback-text").value = "";
}

document.addEventListener("DOMContentLoaded", async () => {
  $("start-form").onsubmit = startRun;
  $("approve").onclick = () => verdict({action: "approve", plan: tablePlan()});
  $("regenerate").onclick = () => verdict({action: "regenerate", comment: $("regen-comment").value});
  $("send-feedback").onclick = sendFeedback;
  $("play").onclick = playChosen;
  $("answer").onclick = async () => {
    const {ok, data} = await api(`/api/runs/${encodeURIComponent(current.name)}/answer`, {text: $("answer-text").value});
    if (!ok) text("run-message", data.error);
  };
  $("show-code").onclick = () => { showDiff = false; if (current) render(current); };
  $("show-diff").onclick = () => { showDiff = true; if (current) render(current); };
  const data = await loadRuns();
  const wanted = new URLSearchParams(location.hash.slice(1)).get("run");
  if (wanted) openRun(wanted);
  else if (data.live) openRun(data.live);
});
