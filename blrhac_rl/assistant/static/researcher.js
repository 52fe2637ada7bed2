// The researcher's page: the password form, then every participant and session with their accuracy. The
// password is sent once; the server answers with a session cookie, which "Log out" and "Next participant on
// this computer" end (the browser never holds the password, so the next participant cannot reach this page).
"use strict";

const $ = (id) => document.getElementById(id);
let idParameter = "participant"; // the study's URL parameter of the participant id

class Unauthorized extends Error {}

async function getJSON(path) {
  const response = await fetch(path);
  if (response.status === 401) throw new Unauthorized();
  const data = await response.json();
  if (!response.ok) throw new Error(data.error.message);
  return data;
}

function showData(shown) {
  $("login").hidden = shown;
  document.querySelectorAll(".data").forEach((node) => { node.hidden = !shown; });
  if (!shown) $("study").hidden = true;
}

function sparkline(values) {
  const ns = "http://www.w3.org/2000/svg";
  const svg = document.createElementNS(ns, "svg");
  svg.setAttribute("viewBox", "0 0 120 30");
  svg.setAttribute("width", "120");
  svg.setAttribute("height", "30");
  svg.setAttribute("class", "chart");
  const step = values.length > 1 ? 116 / (values.length - 1) : 0;
  const line = document.createElementNS(ns, "polyline");
  line.setAttribute("points", values.map((v, i) => (2 + i * step) + "," + (28 - 26 * v)).join(" "));
  line.setAttribute("class", "line");
  svg.appendChild(line);
  return svg;
}

function cell(content) {
  const td = document.createElement("td");
  if (content instanceof Node) td.appendChild(content);
  else td.textContent = content;
  return td;
}

// a participant's text shows as typed, but bidirectional controls (U+202E...) are made visible, and each
// answer is isolated (<bdi>), so no answer can reorder what is around it
const BIDI = /[\u061c\u200e\u200f\u202a-\u202e\u2066-\u2069]/g;

function visible(text) {
  return String(text).replace(BIDI, (c) => "\u27e8U+" + c.charCodeAt(0).toString(16).toUpperCase().padStart(4, "0") + "\u27e9");
}

function answersCell(answers) {
  const td = document.createElement("td");
  Object.entries(answers || {}).forEach(([key, value], k) => {
    const item = document.createElement("span");
    item.className = "answer";
    const name = document.createElement("span");
    name.className = "key";
    name.textContent = (k ? "; " : "") + key + ": ";
    const text = document.createElement("bdi");
    text.textContent = visible(value);
    item.append(name, text);
    td.appendChild(item);
  });
  return td;
}

async function load() {
  let data;
  try {
    data = await getJSON("/api/researcher/sessions");
  } catch (error) {
    if (!(error instanceof Unauthorized)) throw error;
    showData(false);
    $("summary").textContent = "Log in to see the participants.";
    $("password").focus();
    return;
  }
  showData(true);
  const config = await getJSON("/api/config");
  idParameter = config.study.id_parameter || "participant";
  $("link-form").textContent = "/?" + idParameter + "=ID";
  $("summary").textContent = data.sessions.length + " sessions \u00b7 preset " + data.preset +
    (data.study ? " \u00b7 study " + data.study + " \u00b7 conditions " + data.conditions.map(describe).join(", ")
      : " \u00b7 method " + data.method);
  $("accuracy").src = "/api/researcher/accuracy.png?" + Date.now();
  if (data.study) await loadParticipants();
  const body = $("sessions");
  body.replaceChildren();
  data.sessions.forEach((s) => {
    const row = document.createElement("tr");
    [s.id, s.participant || "", (s.condition || "") + (s.practice ? " (practice)" : ""),
      new Date(s.created * 1000).toLocaleString(), s.episodes, s.steps + (s.questions ? " (" + s.questions + " asked)" : "")]
      .forEach((text) => row.appendChild(cell(text)));
    row.appendChild(cell(sparkline(s.accuracy)));
    row.appendChild(cell(s.accuracy.length ? Math.round(100 * s.accuracy[s.accuracy.length - 1]) + "%" : ""));
    row.appendChild(cell(withdrawButton("Withdraw session " + s.id + (s.participant ? " of " + s.participant : "") + ": delete its data",
      () => withdraw("/api/researcher/sessions/", s.id, s.participant ? "participant " + s.participant : "session " + s.id, "summary"))));
    body.appendChild(row);
  });
}

function describe(c) {
  const asking = c.asking ? ", asks at ~" + Math.round(100 * c.asking.expected_ask_rate) + "% of decisions (calibrated)" : "";
  return c.name + " (" + c.method + asking + ")";
}

function withdrawButton(label, action) {
  const button = document.createElement("button");
  button.type = "button";
  button.className = "withdraw";
  button.textContent = "Withdraw";
  button.setAttribute("aria-label", label);
  button.addEventListener("click", action);
  return button;
}

async function loadParticipants() {
  const data = await getJSON("/api/researcher/participants");
  $("study").hidden = false;
  const done = data.participants.filter((p) => p.stage === "done").length;
  const away = data.participants.filter((p) => p.abandoned).length;
  $("study-summary").textContent = data.participants.length + " participants, " + done + " finished" +
    (away ? ", " + away + " abandoned (their place in the balancing freed)" : "");
  const body = $("participants");
  body.replaceChildren();
  data.participants.forEach((p) => {
    const row = document.createElement("tr");
    const played = p.sessions.map((s) => (s.practice ? "practice " : s.condition + " ") + s.accuracy.length).join(", ");
    const stage = p.stage + (p.abandoned ? " (abandoned)" : "") + (p.completion_code ? " \u00b7 code " + p.completion_code : "");
    [p.participant || p.id, p.conditions.join(" \u2192 "), stage, played].forEach((text) => row.appendChild(cell(text)));
    row.appendChild(answersCell(p.answers));
    const who = "participant " + (p.participant || p.id);
    row.appendChild(cell(withdrawButton("Withdraw " + who + ": delete all their data",
      () => withdraw("/api/researcher/participants/", p.id, who, "study-summary"))));
    body.appendChild(row);
  });
}

async function withdraw(route, id, who, where) {
  if (!confirm("Delete every record of " + who + "? This cannot be undone.")) return;
  const response = await fetch(route + encodeURIComponent(id), { method: "DELETE" });
  if (!response.ok && response.status !== 404) {
    $(where).textContent = "Could not withdraw " + who + " (" + response.status + ")";
    return;
  }
  await load();
}

async function post(path, body) {
  return fetch(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
}

$("login-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const response = await post("/api/researcher/login", { password: $("password").value });
  $("password").value = "";
  if (response.status === 204) {
    $("login-status").textContent = "";
    await load();
    return;
  }
  const data = await response.json();
  $("login-status").textContent = response.status === 429
    ? "Too many wrong passwords: try again in " + response.headers.get("Retry-After") + " s."
    : data.error.message;
});

$("logout").addEventListener("click", async () => {
  await post("/api/researcher/logout", {});
  await load();
});

$("next-participant").addEventListener("submit", async (event) => {
  // lab mode: the researcher logs out, and hands this browser to the next participant
  event.preventDefault();
  const id = $("participant-id").value.trim();
  await post("/api/researcher/logout", {});
  location.assign("/?" + encodeURIComponent(idParameter) + "=" + encodeURIComponent(id));
});

load().catch((error) => { $("summary").textContent = "Could not load: " + error.message; });
