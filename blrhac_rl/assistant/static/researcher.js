// The researcher's page: every session with its accuracy curve (the browser sends the Basic-auth password).
"use strict";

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

async function load() {
  const response = await fetch("/api/researcher/sessions");
  const data = await response.json();
  if (!response.ok) throw new Error(data.error.message);
  document.getElementById("summary").textContent = data.sessions.length + " sessions \u00b7 preset " + data.preset +
    (data.study ? " \u00b7 study " + data.study + " \u00b7 conditions " + data.conditions.map((c) => c.name + " (" + c.method + ")").join(", ")
      : " \u00b7 method " + data.method);
  if (data.study) await loadParticipants();
  const body = document.getElementById("sessions");
  data.sessions.forEach((s) => {
    const row = document.createElement("tr");
    const cells = [s.id, s.participant || "", (s.condition || "") + (s.practice ? " (practice)" : ""),
      new Date(s.created * 1000).toLocaleString(), s.episodes, s.steps + (s.questions ? " (" + s.questions + " asked)" : "")];
    cells.forEach((text) => { const td = document.createElement("td"); td.textContent = text; row.appendChild(td); });
    const curve = document.createElement("td");
    curve.appendChild(sparkline(s.accuracy));
    const last = document.createElement("td");
    last.textContent = s.accuracy.length ? Math.round(100 * s.accuracy[s.accuracy.length - 1]) + "%" : "";
    const remove = document.createElement("td");
    const button = document.createElement("button");
    button.type = "button";
    button.className = "withdraw";
    button.textContent = "Withdraw";
    button.setAttribute("aria-label", "Withdraw session " + s.id + (s.participant ? " of " + s.participant : "") + ": delete its data");
    button.addEventListener("click", () => withdraw(s));
    remove.appendChild(button);
    row.append(curve, last, remove);
    body.appendChild(row);
  });
}

async function loadParticipants() {
  const response = await fetch("/api/researcher/participants");
  const data = await response.json();
  if (!response.ok) throw new Error(data.error.message);
  document.getElementById("study").hidden = false;
  const done = data.participants.filter((p) => p.stage === "done").length;
  document.getElementById("study-summary").textContent = data.participants.length + " participants, " + done + " finished";
  const body = document.getElementById("participants");
  body.replaceChildren();
  data.participants.forEach((p) => {
    const row = document.createElement("tr");
    const played = p.sessions.map((s) => (s.practice ? "practice " : s.condition + " ") + s.accuracy.length).join(", ");
    const answers = p.answers ? Object.entries(p.answers).map(([k, v]) => k + ": " + v).join("; ") : "";
    [p.participant || p.id, p.conditions.join(" \u2192 "), p.stage, played, answers].forEach((text) => {
      const td = document.createElement("td");
      td.textContent = text;
      row.appendChild(td);
    });
    const remove = document.createElement("td");
    const button = document.createElement("button");
    button.type = "button";
    button.className = "withdraw";
    button.textContent = "Withdraw";
    button.setAttribute("aria-label", "Withdraw participant " + (p.participant || p.id) + ": delete all their data");
    button.addEventListener("click", () => withdrawParticipant(p));
    remove.appendChild(button);
    row.appendChild(remove);
    body.appendChild(row);
  });
}

async function withdrawParticipant(p) {
  const who = "participant " + (p.participant || p.id);
  if (!confirm("Delete every record of " + who + "? This cannot be undone.")) return;
  const response = await fetch("/api/researcher/participants/" + encodeURIComponent(p.id), { method: "DELETE" });
  if (!response.ok && response.status !== 404) {
    document.getElementById("study-summary").textContent = "Could not withdraw " + who + " (" + response.status + ")";
    return;
  }
  document.getElementById("sessions").replaceChildren();
  document.getElementById("accuracy").src = "/api/researcher/accuracy.png?" + Date.now();
  await load();
}

async function withdraw(session) {
  const who = session.participant ? "participant " + session.participant : "session " + session.id;
  if (!confirm("Delete every record of " + who + "? This cannot be undone.")) return;
  const response = await fetch("/api/researcher/sessions/" + encodeURIComponent(session.id), { method: "DELETE" });
  if (!response.ok && response.status !== 404) {
    document.getElementById("summary").textContent = "Could not withdraw " + who + " (" + response.status + ")";
    return;
  }
  document.getElementById("sessions").replaceChildren();
  document.getElementById("accuracy").src = "/api/researcher/accuracy.png?" + Date.now(); // without them
  await load();
}

document.getElementById("next-participant").addEventListener("submit", (event) => {
  // lab mode: the researcher hands this browser to the next participant
  event.preventDefault();
  const id = document.getElementById("participant-id").value.trim();
  location.assign("/?participant=" + encodeURIComponent(id));
});

load().catch((error) => { document.getElementById("summary").textContent = "Could not load: " + error.message; });
