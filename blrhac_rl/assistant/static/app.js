// The person's page: pick an object, see the agent's proposal, accept it or click where it really goes. A server
// of a study file leads its participants through consent, instructions, the parts of their plan, the
// questionnaire and the completion code; without one the page is a single open-ended session.
"use strict";

// /?participant=ID (a study's platform names the parameter, PROLIFIC_PID for Prolific) is the participant's id,
// and each participant on this browser has their own token; the same id in another browser is the same participant
const QUERY = new URLSearchParams(location.search);
// what the server accepts as an id (never starting with '-' or '.': a spreadsheet would read -1-1 as a formula)
const ID_PATTERN = /^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$/;
let PARTICIPANT = null;
let TOKEN_KEY = "blrhac-session-token";
let STUDY_KEY = "blrhac-participant-token";
const $ = (id) => document.getElementById(id);
let config = null;
let flow = false; // a study's participant (config.study.flow)
let pview = null; // the participant: stage, parts, completion code
let partEnded = false; // the last episode ended a part: the summary offers the next one
let endedPart = { name: "", episodes: 0 }; // that part's name ("Part 1 of 2"), kept in the header with its summary
let view = null;
let selected = null; // the object (type) whose proposal is pending
let busy = false;
let offline = false; // the last request could not reach the server
const RETRY_MS = 2000;
const REDIRECT_MS = 3000; // the completion code shows this long before the platform's completion URL opens

function label(text) {
  return text.replace(/_/g, " ");
}

async function api(method, path, body) {
  const headers = { "Content-Type": "application/json" };
  const token = localStorage.getItem(flow ? STUDY_KEY : TOKEN_KEY);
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
    error.field = data.error ? data.error.field : null;
    throw error;
  }
  return data;
}

class LinkError extends Error {}

function participantFromLink() {
  // the id this link names (null: none); a malformed one is refused here, before anything is created
  const name = config.study.id_parameter || "participant";
  const id = QUERY.get(name);
  if (id === null) return null;
  if (!ID_PATTERN.test(id)) {
    throw new LinkError("The participant id in this link (" + name + "=" + (id.length > 70 ? id.slice(0, 70) + "\u2026" : id) +
      ") is not one this study accepts: it must be 1 to 64 letters, digits, \u2018_\u2019, \u2018-\u2019 or \u2018.\u2019, " +
      "starting with a letter, a digit or \u2018_\u2019.");
  }
  return id;
}

function showProblem(title, text) {
  // a page that cannot start says why, in place of the study (never "connecting\u2026" for good)
  $("stage").hidden = false;
  document.querySelectorAll(".play").forEach((section) => { section.hidden = true; });
  $("episode-label").textContent = config && config.study.flow ? config.study.name.replace(/[-_]/g, " ") : "Tidy-up assistant";
  $("stage-title").textContent = title;
  $("stage-text").replaceChildren(...paragraphs(text));
  $("stage-actions").replaceChildren();
  $("questionnaire").hidden = true;
  $("completion").hidden = true;
}

async function start() {
  config = await api("GET", "/api/config");
  const columns = config.positions
    ? 1 + Math.max(...config.positions.map((p) => p[1]))
    : Math.ceil(Math.sqrt(config.locations.length));
  $("surface").style.gridTemplateColumns = "repeat(" + columns + ", minmax(0, 1fr))";
  flow = config.study.flow;
  PARTICIPANT = participantFromLink();
  const suffix = PARTICIPANT ? ":" + PARTICIPANT : "";
  TOKEN_KEY += suffix;
  STUDY_KEY += suffix;
  if (flow) return startParticipant();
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

async function startParticipant() {
  try {
    pview = localStorage.getItem(STUDY_KEY) ? await api("GET", "/api/participant") : null;
  } catch (error) {
    if (error.status !== 401) throw error;
    pview = null;
  }
  if (pview === null) {
    const body = PARTICIPANT ? { participant: PARTICIPANT } : {};
    const parameters = {};
    (config.study.parameters || []).forEach((name) => { if (QUERY.get(name) !== null) parameters[name] = QUERY.get(name); });
    if (Object.keys(parameters).length) body.parameters = parameters;
    const created = await api("POST", "/api/participants", body);
    localStorage.setItem(STUDY_KEY, created.token);
    pview = created.participant;
  }
  await enterPart();
  render();
}

async function enterPart() {
  // the part in progress: its first episode starts at once (unless another tab of theirs just started it)
  if (pview.stage !== "part") return;
  view = pview.session;
  if (!view.in_episode && view.episodes === 0) {
    try {
      view = await api("POST", "/api/session/episodes", {});
    } catch (error) {
      if (error.status !== 409) throw error;
      view = await api("GET", "/api/session");
    }
  }
  selected = view.pending ? view.pending.object : null;
}

async function resync() {
  // read back where the server says they are (another tab of theirs went on, or an answer was lost)
  partEnded = false;
  if (flow) {
    pview = await api("GET", "/api/participant");
    await enterPart();
    return;
  }
  view = await api("GET", "/api/session");
  if (!view.in_episode && view.episodes === 0) view = await api("POST", "/api/session/episodes", {});
  selected = view.pending ? view.pending.object : null;
}

function partName() {
  const part = pview.parts[pview.part];
  if (part.practice) return "Practice";
  const scored = pview.parts.filter((p) => !p.practice);
  const index = pview.parts.slice(0, pview.part + 1).filter((p) => !p.practice).length;
  return scored.length > 1 ? "Part " + index + " of " + scored.length : "";
}

function paragraphs(text) {
  return text.split(/\n\s*\n/).map((chunk) => {
    const p = document.createElement("p");
    p.textContent = chunk.trim();
    return p;
  });
}

function stageButton(text, action, secondary) {
  const button = document.createElement("button");
  button.type = "button";
  button.textContent = text;
  if (secondary) button.className = "secondary";
  button.addEventListener("click", () => guarded(action));
  return button;
}

const STAGES = {
  consent: () => ({
    title: "Before you start", text: config.study.consent,
    buttons: [stageButton("I agree to take part", () => advance("consent", { agree: true })),
      stageButton("I do not agree", () => advance("consent", { agree: false }), true)],
  }),
  instructions: () => ({
    title: "How it works", text: config.study.instructions,
    buttons: [stageButton("Start", () => advance("instructions", {}))],
  }),
  questionnaire: () => ({ title: "A few questions", text: "Please answer these questions about the assistant.", form: true }),
  done: () => ({
    title: "Thank you",
    text: "You have finished the study." + (pview.completion_url ? " Taking you back to the study\u2019s site\u2026"
      : pview.completion_code ? "" : " You can close this page."),
  }),
  declined: () => ({ title: "Thank you", text: "You chose not to take part. Nothing else is recorded; you can close this page." }),
};

async function advance(stage, body) {
  pview = await api("POST", "/api/participant/" + stage, body);
  await enterPart();
}

function renderStage() {
  const stage = STAGES[pview.stage]();
  $("stage").hidden = false;
  document.querySelectorAll(".play").forEach((section) => { section.hidden = true; });
  $("episode-label").textContent = config.study.name.replace(/[-_]/g, " ");
  $("stage-title").textContent = stage.title;
  $("stage-text").replaceChildren(...paragraphs(stage.text));
  $("stage-actions").replaceChildren(...(stage.buttons || []));
  $("stage-actions").querySelectorAll("button").forEach((b) => { b.disabled = busy; });
  $("questionnaire").hidden = !stage.form;
  if (stage.form && !$("questionnaire").childElementCount) buildQuestionnaire();
  $("completion").hidden = !(pview.stage === "done" && pview.completion_code);
  $("completion-code").textContent = pview.completion_code || "";
  const back = $("completion-link");
  back.hidden = !(pview.stage === "done" && pview.completion_url);
  if (!back.hidden && back.getAttribute("href") !== pview.completion_url) {
    back.href = pview.completion_url; // the platform's completion URL, with the code: the page goes there by itself
    setTimeout(() => location.assign(pview.completion_url), REDIRECT_MS);
  }
}

function buildQuestionnaire() {
  const form = $("questionnaire");
  config.study.questionnaire.forEach((item) => {
    const set = document.createElement("fieldset");
    const legend = document.createElement("legend");
    legend.textContent = item.text;
    set.appendChild(legend);
    if (item.kind === "likert") {
      // one row of equal tap targets (the whole label), whatever the width; the ends' words under it
      const scale = document.createElement("div");
      scale.className = "scale";
      scale.style.gridTemplateColumns = "repeat(" + item.points + ", minmax(0, 1fr))";
      for (let k = 1; k <= item.points; k++) {
        const label = document.createElement("label");
        const input = document.createElement("input");
        input.type = "radio";
        input.name = item.id;
        input.value = String(k);
        label.append(input, document.createTextNode(String(k)));
        if (k === 1 || k === item.points) {
          const end = document.createElement("span");
          end.className = "visually-hidden";
          end.textContent = " (" + (k === 1 ? item.low : item.high) + ")";
          label.appendChild(end);
        }
        scale.appendChild(label);
      }
      const ends = document.createElement("div");
      ends.className = "ends";
      ends.setAttribute("aria-hidden", "true"); // read with the first and last points
      [item.low, item.high].forEach((text) => {
        const end = document.createElement("span");
        end.textContent = text;
        ends.appendChild(end);
      });
      set.append(scale, ends);
    } else {
      const area = document.createElement("textarea");
      area.name = item.id;
      area.maxLength = 2000;
      area.setAttribute("aria-label", item.text);
      set.appendChild(area);
    }
    form.appendChild(set);
  });
  const submit = document.createElement("button");
  submit.type = "submit";
  submit.textContent = "Submit";
  form.appendChild(submit);
  form.addEventListener("submit", (event) => {
    event.preventDefault();
    guarded(async () => {
      const answers = {};
      config.study.questionnaire.forEach((item) => {
        if (item.kind === "likert") {
          const checked = form.querySelector('input[name="' + item.id + '"]:checked');
          if (checked) answers[item.id] = Number(checked.value);
        } else {
          const text = form.querySelector('textarea[name="' + item.id + '"]').value.trim();
          if (text) answers[item.id] = text;
        }
      });
      const missing = config.study.questionnaire.filter((item) => item.kind === "likert" && !(item.id in answers));
      if (missing.length) throw new Error("Please answer: " + missing.map((item) => item.text).join(" / "));
      pview = await api("POST", "/api/participant/questionnaire", { answers });
    });
  });
}

function render() {
  if (flow && pview.stage !== "part" && !partEnded) return renderStage();
  if (flow) {
    $("stage").hidden = true;
    document.querySelectorAll(".play").forEach((section) => { section.hidden = false; });
  }
  const pending = view.pending;
  const part = !flow ? "" : partEnded ? endedPart.name : partName();
  const episodes = !flow ? 0 : partEnded ? endedPart.episodes : pview.parts[pview.part].episodes;
  const of = episodes ? " of " + episodes : "";
  $("episode-label").textContent = (part ? part + " \u00b7 " : "") + (view.in_episode
    ? "Episode " + (view.episodes + 1) + of + " \u00b7 " + view.placed.length + " of " + view.rack.length + " placed"
    : "Episode " + view.episodes + of + " finished");
  renderRack();
  renderSurface(pending);
  const asking = Boolean(pending && pending.ask); // the agent is unsure: it asks instead of suggesting
  $("accept").disabled = !pending || busy || asking;
  $("rack-hint").textContent = !view.in_episode
    ? "Episode " + view.episodes + " is done. Press \u201c" + nextText() + "\u201d to go on."
    : pending
      ? "Place the " + label(config.objects[pending.object]) + " first."
      : "Click the object you pick up next (or press its number).";
  $("surface-hint").textContent = asking
    ? "The assistant is not sure: where does the " + label(config.objects[pending.object]) + " go? Click its spot."
    : pending
      ? "Suggested: " + label(config.locations[pending.location]) + ". Accept it, or click the free spot you want."
      : "\u00a0";
  const finished = !view.in_episode && view.episodes > 0;
  const shown = view.accuracy !== null; // a study may keep the accuracy from its participants (show_accuracy)
  $("summary").hidden = shown ? view.accuracy.length === 0 : !finished;
  $("summary-title").textContent = finished ? "Episode " + view.episodes + " finished" : "Your episodes so far";
  $("next").hidden = !finished;
  $("next").textContent = nextText();
  $("chart").hidden = !shown;
  if (!shown) $("summary-text").textContent = "Well done. Press \u201c" + nextText() + "\u201d when you are ready.";
  if (shown && view.accuracy.length) {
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
  // A location holds config.capacities[l] objects: it stays choosable while it has a free place. One of capacity 1
  // shows its object; a larger one lists what it holds (each marked as placed as suggested or not) and its free places.
  const surface = $("surface");
  surface.replaceChildren();
  const outcomes = config.locations.map(() => []); // per location, in arrival order (view.contents' order)
  view.placed.forEach((step) => { outcomes[step.location].push(step.location === step.proposal ? "accepted" : "corrected"); });
  config.locations.forEach((name, location) => {
    const cell = document.createElement("button");
    cell.type = "button";
    cell.dataset.location = location;
    const capacity = config.capacities[location];
    const held = view.contents[location];
    const free = view.free[location];
    const suggested = pending && !pending.ask && pending.location === location;
    const classes = ["cell", free > 0 ? "vacant" : "occupied"];
    if (free === 0) classes.push(outcomes[location][held.length - 1] || "accepted");
    if (free > 0 && held.length) classes.push("holding");
    if (free > 0 && pending) classes.push("choosable");
    if (suggested) classes.push("proposed");
    cell.className = classes.join(" ");
    if (config.positions) {
      cell.style.gridRow = String(config.positions[location][0] + 1);
      cell.style.gridColumn = String(config.positions[location][1] + 1);
    }
    cell.disabled = busy || free === 0 || !pending;
    const title = document.createElement("span");
    title.className = "name";
    title.textContent = label(name);
    const suggestion = suggested ? "suggested for the " + label(config.objects[pending.object]) : "";
    if (capacity === 1) {
      const item = document.createElement("span");
      item.className = "item";
      item.textContent = held.length ? label(config.objects[held[0]]) : suggestion;
      cell.append(title, item);
    } else {
      const items = document.createElement("span");
      items.className = "items";
      held.forEach((object, k) => {
        const item = document.createElement("span");
        item.className = "item " + outcomes[location][k];
        item.textContent = label(config.objects[object]);
        items.appendChild(item);
      });
      if (suggestion) {
        const item = document.createElement("span");
        item.className = "item suggestion";
        item.textContent = suggestion;
        items.appendChild(item);
      }
      const places = document.createElement("span");
      places.className = "places";
      places.textContent = free === 0 ? "full (" + capacity + " of " + capacity + ")" : free + " of " + capacity + " places free";
      cell.append(title, items, places);
    }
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

function nextText() {
  if (!partEnded) return "Next episode";
  return pview.stage === "part" ? "Go on to the next part" : "Go on";
}

async function guarded(action) {
  if (busy) return;
  busy = true;
  $("status").textContent = "";
  try {
    await action();
  } catch (error) {
    if (error.offline) return reconnect();
    if (error.status === 409 || (error.status === 422 && !String(error.field).startsWith("answers"))) {
      // not now, or not any more (that spot is taken): this page was behind (another tab or window of theirs went
      // on); catch up. A refused answer of the questionnaire is theirs to correct: its message stays.
      try {
        await resync();
        $("status").textContent = "This page was behind (the study went on in another tab or window); it now shows where you are.";
      } catch (again) {
        $("status").textContent = again.message;
      }
    } else {
      $("status").textContent = error.message;
    }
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
  let message = "Reconnected. Carry on where you were.";
  for (let attempt = 1; ; attempt++) {
    $("status").textContent = "The server cannot be reached. Retrying every " + RETRY_MS / 1000 + " s (attempt " + attempt + ")\u2026";
    await new Promise((resolve) => setTimeout(resolve, RETRY_MS));
    try {
      await resync(); // the participant and their part too: a lost answer may have ended a part
      break;
    } catch (error) {
      if (!error.offline) {
        message = error.message;
        break;
      }
    }
  }
  offline = false;
  busy = false;
  $("status").textContent = message;
  render();
}

function onKey(event) {
  if (event.target.closest && event.target.closest("input, textarea")) return;
  if (event.key === "Enter" && view && view.pending && !view.pending.ask && !busy) {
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
    const part = flow ? pview.part : null;
    if (flow && step.episode_done) {
      const name = { name: partName(), episodes: pview.parts[part].episodes };
      pview = await api("GET", "/api/participant");
      partEnded = pview.stage !== "part" || pview.part !== part; // this session's view stays for the summary
      if (partEnded) endedPart = name;
    }
    if (!partEnded) view = await api("GET", "/api/session");
    else view = { ...view, in_episode: false, episodes: step.episodes, pending: null,
      accuracy: view.accuracy === null ? null : view.accuracy.concat([step.accuracy]),
      placed: view.placed.concat([{ object: step.object, proposal: step.proposal, location: step.location }]),
      contents: view.contents.map((held, l) => (l === step.location ? held.concat([step.object]) : held)),
      free: view.free.map((f, l) => (l === step.location ? f - 1 : f)) };
    if (step.episode_done) $("next").focus();
  });
}

$("accept").addEventListener("click", () => { if (view.pending && !view.pending.ask) place(view.pending.location); });
document.addEventListener("keydown", onKey);
$("next").addEventListener("click", () => guarded(async () => {
  if (partEnded) {
    partEnded = false;
    return enterPart();
  }
  view = await api("POST", "/api/session/episodes", {});
}));
document.addEventListener("visibilitychange", () => {
  // back to this tab: what another tab of theirs did since shows at once
  if (document.visibilityState === "visible" && (pview !== null || view !== null) && !busy && !offline) guarded(resync);
});
start().catch((error) => {
  if (error instanceof LinkError) return showProblem("This link is not valid", error.message + " Please open the study from the link you were given, or tell the researcher.");
  showProblem("The study could not start", (error.status === 429 ? "The study is busy or full right now. Please try again in a minute. "
    : "") + "(" + error.message + ")");
});
