// The person's page: pick an object, see the agent's proposal, accept it or click where it really goes.
"use strict";

// /?participant=ID (as crowd platforms pass it) labels the session, and each participant on this browser has their own
const PARTICIPANT = new URLSearchParams(location.search).get("participant");
const TOKEN_KEY = "blrhac-session-token" + (PARTICIPANT ? ":" + PARTICIPANT : "");
const $ = (id) => document.getElementById(id);
let config = null;
let view = null;
let selected = null; // the object (type) whose proposal is pending
let busy = false;
let offline = false; // the last request could not reach the server
const RETRY_MS = 2000;

function label(text) {
  return text.replace(/_/g, " ");
}

async function api(method, path, body) {
  const headers = { "Content-Type": "application/json" };
  const token = localStorage.getItem(TOKEN_KEY);
  if (token) headers.Authorization = "Bearer " + token;
  let response;
  try {
    response = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (cause) {
    const error = new Error("The server cannot be reached.");
    error.offline = true;
    throw error;
  }
  const data = await response.json();
  if (!response.ok) {
    const error = new Error(data.error ? data.error.field + ": " + data.error.message : response.statusText);
    error.status = response.status;
    throw error;
  }
  return data;
}

async function start() {
  config = await api("GET", "/api/config");
  const columns = config.positions
    ? 1 + Math.max(...config.positions.map((p) => p[1]))
    : Math.ceil(Math.sqrt(config.locations.length));
  $("surface").style.gridTemplateColumns = "repeat(" + columns + ", minmax(0, 1fr))";
  try {
    view = localStorage.getItem(TOKEN_KEY) ? await api("GET", "/api/session") : null;
  } catch (error) {
    if (error.status !== 401) throw error;
    view = null;
  }
  if (view === null) {
    const created = await api("POST", "/api/sessions", PARTICIPANT ? { participant: PARTICIPANT } : {});
    localStorage.setItem(TOKEN_KEY, created.token);
    view = created.session;
  }
  if (!view.in_episode && view.episodes === 0) view = await api("POST", "/api/session/episodes", {});
  selected = view.pending ? view.pending.object : null;
  render();
}

function render() {
  const pending = view.pending;
  $("episode-label").textContent = view.in_episode
    ? "Episode " + (view.episodes + 1) + " \u00b7 " + view.placed.length + " of " + view.rack.length + " placed"
    : "Episode " + view.episodes + " finished";
  renderRack();
  renderSurface(pending);
  $("accept").disabled = !pending || busy;
  $("rack-hint").textContent = !view.in_episode
    ? "Episode " + view.episodes + " is done. Press \u201cNext episode\u201d to start the next one."
    : pending
      ? "Place the " + label(config.objects[pending.object]) + " first."
      : "Click the object you pick up next (or press its number).";
  $("surface-hint").textContent = pending
    ? "Suggested: " + label(config.locations[pending.location]) + ". Accept it, or click the free spot you want."
    : "\u00a0";
  const finished = !view.in_episode && view.episodes > 0;
  $("summary").hidden = view.accuracy.length === 0;
  $("summary-title").textContent = finished ? "Episode " + view.episodes + " finished" : "Your episodes so far";
  $("next").hidden = !finished;
  if (view.accuracy.length) {
    const last = view.accuracy[view.accuracy.length - 1];
    $("summary-text").textContent =
      "The assistant placed " + Math.round(100 * last) + "% of the objects where you wanted them in episode " +
      view.accuracy.length + ".";
    drawChart(view.accuracy);
  }
}

function renderRack() {
  const rack = $("rack");
  rack.replaceChildren();
  if (!view.in_episode) return;
  let number = 0;
  view.remaining.forEach((count, object) => {
    for (let i = 0; i < count; i++) {
      number += 1;
      const item = document.createElement("div");
      item.setAttribute("role", "listitem");
      const button = document.createElement("button");
      button.type = "button";
      const chosen = selected === object && i === 0; // one chip per instance: the first of its kind stands for the one in hand
      button.className = "object" + (chosen ? " selected" : "");
      button.dataset.object = object;
      button.dataset.key = number;
      button.textContent = label(config.objects[object]);
      button.setAttribute("aria-keyshortcuts", String(number));
      button.disabled = busy || (view.pending !== null && !chosen);
      if (number <= 9) button.dataset.hint = String(number); // drawn by the stylesheet, not part of the name
      button.addEventListener("click", () => pick(object));
      item.appendChild(button);
      rack.appendChild(item);
    }
  });
}

function renderSurface(pending) {
  const surface = $("surface");
  surface.replaceChildren();
  const outcome = {};
  view.placed.forEach((step) => { outcome[step.location] = step.location === step.proposal ? "accepted" : "corrected"; });
  config.locations.forEach((name, location) => {
    const cell = document.createElement("button");
    cell.type = "button";
    cell.dataset.location = location;
    const content = view.occupancy[location];
    const classes = ["cell", content ? "occupied" : "vacant"];
    if (content) classes.push(outcome[location] || "accepted");
    if (!content && pending) classes.push("choosable");
    if (pending && pending.location === location) classes.push("proposed");
    cell.className = classes.join(" ");
    if (config.positions) {
      cell.style.gridRow = String(config.positions[location][0] + 1);
      cell.style.gridColumn = String(config.positions[location][1] + 1);
    }
    cell.disabled = busy || Boolean(content) || !pending;
    const title = document.createElement("span");
    title.className = "name";
    title.textContent = label(name);
    const item = document.createElement("span");
    item.className = "item";
    item.textContent = content ? label(config.objects[content - 1]) : pending && pending.location === location ? "suggested for the " + label(config.objects[pending.object]) : "";
    cell.append(title, item);
    cell.addEventListener("click", () => place(location));
    surface.appendChild(cell);
  });
}

function drawChart(accuracy) {
  const svg = $("chart");
  const ns = "http://www.w3.org/2000/svg";
  svg.replaceChildren();
  const x0 = 30, y0 = 120, width = 280, height = 100;
  const add = (tag, attrs, text) => {
    const node = document.createElementNS(ns, tag);
    Object.entries(attrs).forEach(([k, v]) => node.setAttribute(k, v));
    if (text !== undefined) node.textContent = text;
    svg.appendChild(node);
    return node;
  };
  add("line", { x1: x0, y1: y0, x2: x0 + width, y2: y0, class: "axis" });
  add("line", { x1: x0, y1: y0, x2: x0, y2: y0 - height, class: "axis" });
  add("text", { x: 2, y: y0 - height + 4 }, "100%");
  add("text", { x: 12, y: y0 + 3 }, "0%");
  add("text", { x: x0 + width / 2 - 20, y: y0 + 28 }, "episode");
  const step = accuracy.length > 1 ? width / (accuracy.length - 1) : 0;
  const points = accuracy.map((a, i) => [x0 + (accuracy.length > 1 ? i * step : width / 2), y0 - a * height]);
  add("polyline", { points: points.map((p) => p.join(",")).join(" "), class: "line" });
  const every = Math.ceil(accuracy.length / 10); // at most ten labels, so they never overlap
  points.forEach(([x, y], i) => {
    add("circle", { cx: x, cy: y, r: 3, class: "dot" }).setAttribute("data-episode", i + 1);
    if (i % every === 0 || i === accuracy.length - 1) {
      add("text", { x: x - 3, y: y0 + 13, class: "tick" }, String(i + 1));
      add("text", { x: x - 9, y: y - 7, class: "value" }, Math.round(100 * accuracy[i]) + "%");
    }
  });
}

async function guarded(action) {
  if (busy) return;
  busy = true;
  $("status").textContent = "";
  try {
    await action();
  } catch (error) {
    if (error.offline) return reconnect();
    $("status").textContent = error.message;
  } finally {
    if (!offline) {
      busy = false;
      render();
    }
  }
}

async function reconnect() {
  // what was answered is on the server; read it back rather than send the click again
  offline = true;
  render();
  for (let attempt = 1; ; attempt++) {
    $("status").textContent = "The server cannot be reached. Retrying every " + RETRY_MS / 1000 + " s (attempt " + attempt + ")\u2026";
    await new Promise((resolve) => setTimeout(resolve, RETRY_MS));
    try {
      view = await api("GET", "/api/session");
      break;
    } catch (error) {
      if (!error.offline) {
        $("status").textContent = error.message;
        break;
      }
    }
  }
  offline = false;
  busy = false;
  selected = view && view.pending ? view.pending.object : null;
  $("status").textContent = "Reconnected. Carry on where you were.";
  render();
}

function onKey(event) {
  if (event.target.closest && event.target.closest("input, textarea")) return;
  if (event.key === "Enter" && view && view.pending && !busy) {
    event.preventDefault();
    place(view.pending.location);
  } else if (event.key === "Enter" && view && !view.in_episode && !busy && !$("next").hidden) {
    event.preventDefault();
    $("next").click();
  } else if (/^[1-9]$/.test(event.key) && view && view.in_episode && !view.pending && !busy) {
    const chip = document.querySelector('#rack button.object[data-key="' + event.key + '"]');
    if (chip && !chip.disabled) chip.click();
  }
}

function pick(object) {
  return guarded(async () => {
    const proposal = await api("POST", "/api/session/propose", { object });
    selected = object;
    view.pending = proposal;
  });
}

function place(location) {
  return guarded(async () => {
    const step = await api("POST", "/api/session/correct", { location });
    selected = null;
    view = await api("GET", "/api/session");
    if (step.episode_done) $("next").focus();
  });
}

$("accept").addEventListener("click", () => { if (view.pending) place(view.pending.location); });
document.addEventListener("keydown", onKey);
$("next").addEventListener("click", () => guarded(async () => { view = await api("POST", "/api/session/episodes", {}); }));
start().catch((error) => { $("status").textContent = "Could not start: " + error.message; });
