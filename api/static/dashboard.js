// The caregiver dashboard: plain JavaScript, no build step, nothing loaded from elsewhere.
// Everything it shows comes from the daemon: a snapshot and the event stream over the WebSocket,
// and REST for commands, settings, profiles and the meal log.
"use strict";

(() => {
  const API = "/api/v1";
  const $ = (id) => document.getElementById(id);
  const SVG_NS = "http://www.w3.org/2000/svg";

  const params = new URLSearchParams(location.search);
  let token = params.get("token") || localStorage.getItem("feedd-token") || "";
  let status = null;
  let settings = null;
  let settingsSchema = null;
  let mealId = null; // the meal the chart shows
  let mealIsCurrent = false;
  let bites = [];
  let ws = null;
  let retryMs = 500;
  let statusTimer = null;
  let scanTimer = null;
  let scanIndex = -1;
  let settingsDirty = false;

  // ---------------------------------------------------------------- talking to the daemon

  function authHeaders(json) {
    const h = {};
    if (token) h.Authorization = "Bearer " + token;
    if (json) h["Content-Type"] = "application/json";
    return h;
  }

  async function api(method, path, body) {
    // Every POST/PUT/PATCH says it is JSON, with or without a body: the daemon refuses any other
    // (a cross-origin page cannot send this header without a CORS preflight, which is never granted).
    const json = body !== undefined || method === "POST" || method === "PUT" || method === "PATCH";
    const init = { method, headers: authHeaders(json) };
    if (body !== undefined) init.body = JSON.stringify(body);
    const response = await fetch(API + path, init);
    if (response.status === 401) askForToken();
    const data = response.status === 204 ? null : await response.json().catch(() => null);
    if (!response.ok) {
      const err = new Error((data && data.message) || response.statusText);
      err.status = response.status;
      err.body = data;
      throw err;
    }
    return data;
  }

  function withToken(url) {
    return token ? url + (url.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(token) : url;
  }

  function askForToken() {
    $("token-box").hidden = false;
    $("token-input").focus();
  }

  $("token-form").addEventListener("submit", (e) => {
    e.preventDefault();
    token = $("token-input").value.trim();
    localStorage.setItem("feedd-token", token);
    $("token-box").hidden = true;
    if (ws) ws.close();
    else connect();
  });

  // ---------------------------------------------------------------- commands

  async function send(command, args) {
    say("");
    try {
      const body = args ? { args } : undefined;
      const result = await api("POST", "/commands/" + command, body);
      // "taken", not "done": the robot has started on it (the state says how far it got)
      if (JOB_COMMANDS.has(command)) sayJob(words(command) + ": taken", true);
      else say(words(command) + ": done", true);
      if (result && result.state_after) applyState({ state: result.state_after });
      scheduleStatus();
      return true;
    } catch (err) {
      if (JOB_COMMANDS.has(command)) sayJob(words(command) + " was not taken: " + err.message);
      else say(words(command) + " was not taken: " + err.message);
      return false;
    }
  }

  function words(command) {
    const names = {
      go: "Go", pause: "Pause", resume: "Resume", cancel: "Cancel", estop: "E-stop", reset: "Reset",
      start_meal: "Start meal", end_meal: "End meal", skip: "Skip", rescoop: "Scoop again",
      resume_meal: "Resume meal", drink: "Drink", give: "Give", open: "Open the hand", less: "Tilt back",
    };
    return names[command] || command;
  }

  // The other jobs answer beside their own buttons too (the main message is far from them).
  const JOB_COMMANDS = new Set(["drink", "give", "open", "less"]);
  function sayJob(text, ok) {
    const el = $("jobs-message");
    el.textContent = text;
    el.classList.toggle("ok", Boolean(ok));
  }

  function say(text, ok) {
    const el = $("message");
    el.textContent = text;
    el.classList.toggle("ok", Boolean(ok));
  }

  function commandOf(button) {
    if (button.id === "btn-pause" && status && status.state === "paused") return "resume";
    return button.dataset.command;
  }

  document.querySelectorAll("button[data-command]").forEach((button) => {
    button.addEventListener("click", () => send(commandOf(button)));
  });
  $("banner-reset").addEventListener("click", () => send("reset"));

  // Shortcuts for a keyboard (or a switch interface that types keys). Escape stops the robot from anywhere.
  document.addEventListener("keydown", (e) => {
    if (e.key === "Escape") {
      e.preventDefault();
      send("estop");
      return;
    }
    const typing = ["INPUT", "SELECT", "TEXTAREA"].includes(document.activeElement.tagName);
    if (typing || e.ctrlKey || e.metaKey || e.altKey) return;
    const key = e.key.toLowerCase();
    if (key === "g") send("go");
    else if (key === "p") send(status && status.state === "paused" ? "resume" : "pause");
    else if (key === "c") send("cancel");
  });

  // ---------------------------------------------------------------- single-switch scanning

  const scanButtons = () => Array.from(document.querySelectorAll("#primary-controls .btn"));

  function scanStep() {
    const buttons = scanButtons();
    buttons.forEach((b) => b.classList.remove("scan-lit"));
    scanIndex = (scanIndex + 1) % buttons.length;
    buttons[scanIndex].classList.add("scan-lit");
    buttons[scanIndex].focus(); // the switch's Space or Enter presses the focused button
  }

  function setScanning() {
    clearInterval(scanTimer);
    scanButtons().forEach((b) => b.classList.remove("scan-lit"));
    if (!$("scan-on").checked) return;
    const seconds = Math.min(10, Math.max(0.5, Number($("scan-seconds").value) || 2));
    scanIndex = -1;
    scanStep();
    scanTimer = setInterval(scanStep, seconds * 1000);
  }

  $("scan-on").addEventListener("change", setScanning);
  $("scan-seconds").addEventListener("change", setScanning);

  // ---------------------------------------------------------------- status

  function capital(text) {
    return text ? text.charAt(0).toUpperCase() + text.slice(1) : "";
  }

  function applyState(data) {
    status = Object.assign({}, status || {}, data);
    renderStatus();
  }

  function renderStatus() {
    if (!status) return;
    $("state-words").textContent = capital(status.description || status.state);
    $("state-words").dataset.state = status.state;
    $("waiting-for").textContent = capital(status.waiting_for) || "Nothing: it is working";
    const meal = status.meal;
    $("meal-line").textContent = meal
      ? `Meal of ${meal.food || "food"}: bite ${meal.bite_index}, ${meal.bites_taken} taken` +
        ` · autonomy ${status.autonomy}` + (status.profile ? ` · profile ${status.profile}` : "")
      : `No meal open · autonomy ${status.autonomy}` + (status.profile ? ` · profile ${status.profile}` : "");
    $("btn-pause").firstChild.textContent = status.state === "paused" ? "Resume " : "Pause ";
    if (status.mouth) {
      $("mouth-line").textContent =
        `mouth seen ${Number(status.mouth.age_s).toFixed(1)} s ago (${status.mouth.method || "?"})`;
    }
    renderBanner();
    renderLock();
    renderResumable();
    renderSpeech();
    renderFlows();
  }

  // ---------------------------------------------------------------- other jobs: drink, give, tools
  // Each flow's part of the status is read only when it is there ("drink", "give", "objects"), so a
  // daemon without a flow shows nothing of it rather than breaking.

  const spaced = (text) => capital(String(text || "").replace(/_/g, " "));
  const number = (value, digits) => (value == null || !isFinite(Number(value)) ? "?" : Number(value).toFixed(digits));

  function sipMl(sip) {
    return typeof sip === "number" ? { ml: sip, spilled: null } : { ml: sip && sip.ml, spilled: sip && sip.spilled_ml };
  }

  // A flow's sub-task may lead with its number ("4 tilt"): "Step 4: tilt" (0: getting ready).
  function stepWords(text) {
    const m = /^(\d+)\s+(.*)$/.exec(String(text || ""));
    if (!m) return spaced(text);
    return m[1] === "0" ? `Getting ready: ${m[2]}` : `Step ${m[1]}: ${m[2]}`;
  }

  function renderFlows() {
    // A flow publishes its dict whether it runs or not: it is shown while it runs, or has a result.
    const drink = status.drink;
    const drinking = Boolean(drink && drink.sub_task);
    // Stopped before its end (a fault, an e-stop): the run is open, and the cup may be in the hand.
    const stopped = Boolean(drink && !drinking && drink.under_way);
    const showDrink = Boolean(drink && (drinking || stopped || (drink.sips || []).length));
    const give = status.give;
    const showGive = Boolean(give && give.stage);
    const giving = showGive && !give.result; // a finished give keeps its stage and says its result
    const flow = status.flow || (drinking ? "drink" : giving ? "give" : null);
    // At rest nothing runs, whichever flow ran last.
    const resting = status.state === "idle";
    $("flow-line").textContent = flow && flow !== "feed" && !resting ? `Running now: ${spaced(flow)}` : "";
    $("drink-box").hidden = !showDrink;
    if (showDrink) {
      $("drink-step").textContent = drinking ? stepWords(drink.sub_task)
        : stopped ? (drink.holding_cup ? "Stopped with the cup in the hand" : "Stopped before the end")
        : "last drink";
      $("btn-less").hidden = !(drinking && drink.can_tilt_back); // Go tilts on; this tilts back
      const max = Number(drink.tilt_max_deg) || 0;
      const tilt = Number(drink.tilt_deg) || 0;
      $("drink-tilt").max = max > 0 ? max : 1;
      $("drink-tilt").value = Math.max(0, tilt);
      $("drink-tilt-words").textContent = `${number(tilt, 0)}° of ${max > 0 ? number(max, 0) : "?"}°`;
      const sips = (drink.sips || []).map(sipMl);
      const spilled = sips.reduce((sum, s) => sum + (Number(s.spilled) || 0), 0);
      $("drink-sips").textContent = sips.length
        ? `${sips.length} sip(s): ` + sips.map((s) => `${number(s.ml, 1)} ml`).join(", ") +
          (spilled > 0 ? ` (${spilled.toFixed(1)} ml spilled)` : "")
        : "No sip yet.";
    }
    $("give-box").hidden = !showGive;
    if (showGive) {
      const what = give.object ? ` · ${give.object}` : "";
      const why = give.reason ? ` · ${give.reason}` : "";
      $("give-step").textContent = giving ? spaced(give.stage) + what
        : `last give: ${give.handed_over ? "handed over" : spaced(give.result).toLowerCase()}${what}${why}`;
    }
    // "Open" only while the give flow waits for it (the gripper releases nothing otherwise).
    const waitsForOpen = Boolean(give) &&
      (/open/i.test(give.stage || "") || (Boolean(give.holding) && /\bopen\b/i.test(status.waiting_for || "")));
    $("btn-open").hidden = !waitsForOpen;
    drawObjects();
  }

  const objectId = (obj) => (obj.id != null ? obj.id : obj.object_id != null ? obj.object_id : obj.name);

  const STALE_TABLE_S = 5; // the table camera runs at a few Hz while it looks: older is a past picture

  function drawObjects() {
    const overlay = $("objects-overlay");
    const img = $("workspace-img");
    const objects = (status && Array.isArray(status.objects)) ? status.objects : [];
    const width = img.naturalWidth || 640;
    const height = img.naturalHeight || 480;
    overlay.setAttribute("viewBox", `0 0 ${width} ${height}`);
    overlay.setAttribute("preserveAspectRatio", "none");
    overlay.replaceChildren();
    const named = [];
    objects.forEach((obj) => {
      const box = obj.bbox_px;
      if (!Array.isArray(box) || box.length !== 4 || !box.every((v) => isFinite(Number(v)))) return;
      const [x, y, w, h] = box.map(Number);
      const name = obj.name || obj.kind || "object";
      named.push(obj.side ? `${name} (${obj.side})` : name);
      const rect = svg("rect", { class: "object-box", x, y, width: w, height: h, tabindex: "0", role: "button",
        "data-object": String(objectId(obj)), "aria-label": `Give the ${name}` }, overlay);
      svg("title", {}, rect).textContent = `Tap to have the ${name} given`;
      const label = svg("text", { class: "object-name", x: x + 2, y: Math.max(14, y - 4),
        "font-size": Math.max(11, Math.round(height / 30)) }, overlay);
      label.textContent = name;
      const pick = () => {
        overlay.querySelectorAll(".object-box").forEach((r) => r.classList.remove("picked"));
        rect.classList.add("picked");
        send("give", { object_id: objectId(obj) });
      };
      rect.addEventListener("click", pick);
      rect.addEventListener("keydown", (e) => { if (e.key === "Enter" || e.key === " ") { e.preventDefault(); pick(); } });
    });
    // The camera looks at the table only while a job needs it: an older picture says how old it is,
    // so a cup shown on its stand while the robot holds it is not taken for the present.
    const ages = objects.map((o) => Number(o.age_s)).filter((a) => isFinite(a));
    const age = ages.length ? Math.min(...ages) : 0;
    const seen = age > STALE_TABLE_S ? `Table as seen ${Math.round(age)} s ago` : "Table";
    overlay.classList.toggle("stale", age > STALE_TABLE_S);
    $("objects-line").textContent = named.length
      ? `${seen}: ${named.join(", ")}. Tap one to have it given.` : "Table: no objects seen yet";
  }

  $("give-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    const description = $("give-text").value.trim();
    if (!description) { $("give-text").focus(); return; }
    if (await send("give", { description })) $("give-text").value = "";
  });

  $("btn-calibrate").addEventListener("click", async () => {
    sayJob("Calibrating the camera…", true);
    try {
      const answer = (await api("POST", "/calibration/camera")) || {};
      if (answer.ok === false) { sayJob("Calibrate camera: " + (answer.reason || answer.code)); return; }
      const figures = Object.entries(answer).filter(([, v]) => typeof v === "number")
        .slice(0, 4).map(([k, v]) => `${k.replace(/_/g, " ")} ${v.toFixed(2)}`);
      sayJob("Camera calibrated" + (figures.length ? ": " + figures.join(", ") : ""), true);
    } catch (err) {
      sayJob("Calibrate camera: " + err.message);
    }
  });

  const DRINK_ENDS = {
    done: "The drink is done: the cup is back on the table",
    cancelled: "The drink was cancelled: the cup is back on the table",
    face_lost: "The drink stopped: the face was lost from view",
    missed: "The drink stopped: the hand did not hold the cup",
    grasp_askew: "The drink stopped: the cup could not be held square, so it was left standing",
  };

  // What a tool change means to the person watching: why the hand let a cup go, not an action code.
  function toolWords(data) {
    const mm = isFinite(Number(data.width)) && data.width !== null ? ` (${Math.round(1000 * Number(data.width))} mm)` : "";
    const thing = typeof data.object === "string" && data.object ? `the ${data.object}` : "the object";
    const empty = data.result === "empty" ? ": the fingers closed on nothing" : data.result === "failed" ? ": the gripper failed" : "";
    switch (`${data.tool}/${data.action}`) {
      case "spoon/take": return `Took the spoon from its holder${empty}`;
      case "spoon/put_away": return "Put the spoon in its holder";
      case "cup_rim/take_cup": return `Closed the hand on the cup${mm}${empty}`;
      case "cup_rim/let_go_askew": return `Let the cup go: it was held off its axis${mm}; looking at it again`;
      case "cup_rim/put_back_cup": return "Put the cup back and let go";
      case "cup_rim/drink_done": return DRINK_ENDS[data.result] || `The drink ended: ${spaced(data.result || "done")}`;
      case "object/grasped": return `Picked up ${thing}${mm}`;
      case "object/released": return `Let go of ${thing}`;
      default: return null;
    }
  }

  function onTool(data) {
    const what = [data.tool, data.action, data.result].filter((v) => typeof v === "string" && v);
    $("tool-line").textContent = toolWords(data) || "Tool change: " + (what.length ? what.map(spaced).join(" · ").toLowerCase()
      : Object.entries(data).filter(([, v]) => typeof v === "string").map(([k, v]) => `${k} ${v}`).join(", "));
  }

  // A safety event the robot handled by itself (it backed off from a push, re-enabled an arm at rest):
  // the latched faults have the banner, these would otherwise go unseen.
  const SAFETY_WORDS = {
    contact_force: "Backed off",
    watchdog_at_rest: "Recovered",
    face_lost: "Backed off",
    camera_frozen: "Camera frozen",
  };
  function onFaultEvent(data) {
    const message = typeof data.message === "string" ? data.message : "";
    if (!message) return;
    const line = $("safety-line");
    const lead = SAFETY_WORDS[data.code] || "Safety";
    line.textContent = `${lead}: ${message} (${new Date().toLocaleTimeString()})`;
    line.hidden = false;
  }

  // A meal the daemon found interrupted (a crash, a power cut): offered, never resumed by itself.
  function renderResumable() {
    const meal = status.resumable_meal;
    const button = $("btn-resume-meal");
    button.hidden = !meal || Boolean(status.meal);
    if (meal) {
      button.textContent = `Resume meal (${meal.food || "food"}, ${meal.bites_taken} bites taken)`;
    }
  }

  // What speech heard, and a spoken motion waiting for its yes, so a caregiver can see why it moved or not.
  function renderSpeech() {
    const speech = status.health && status.health.inputs && status.health.inputs.speech;
    const pending = speech && speech.pending;
    $("confirm-box").hidden = !pending;
    if (pending) $("confirm-text").textContent = `Heard: ${pending.read_back}`;
    const recent = (speech && speech.recent) || [];
    const list = $("heard-list");
    list.replaceChildren();
    recent.slice(-6).reverse().forEach((entry) => {
      const item = document.createElement("li");
      const heard = document.createElement("span");
      heard.textContent = `"${entry.heard || entry.transcript || ""}" `;
      const decision = document.createElement("span");
      const kind = entry.decision || "";
      decision.className = "decision " + (["taken", "confirmed"].includes(kind) ? "taken"
        : kind === "pending" ? "pending" : "refused");
      const why = entry.reason ? `: ${entry.reason}` : entry.command ? `: ${entry.command}` : "";
      const confidence = entry.confidence == null ? "" : ` (confidence ${Number(entry.confidence).toFixed(2)})`;
      decision.textContent = `${kind}${why}${confidence}`;
      item.append(heard, decision);
      list.append(item);
    });
    $("heard-empty").hidden = recent.length > 0;
  }

  async function answerReadBack(accept) {
    try {
      const outcome = await api("POST", "/speech/confirm", { accept });
      const result = outcome && outcome.command;
      if (!accept) say("Dropped: nothing moves", true);
      else if (result && result.accepted) say(`Confirmed: ${words(result.command)}`, true);
      else say("Not taken: " + ((result && result.reason) || (outcome && outcome.reason) || "nothing was waiting"));
    } catch (err) {
      say("The answer was not taken: " + err.message);
    }
    scheduleStatus();
  }
  $("confirm-yes").addEventListener("click", () => answerReadBack(true));
  $("confirm-no").addEventListener("click", () => answerReadBack(false));

  function renderBanner() {
    const banner = $("banner");
    banner.classList.remove("fault", "offline");
    if (!ws || ws.readyState !== WebSocket.OPEN) {
      banner.hidden = false;
      banner.classList.add("offline");
      $("banner-title").textContent = "No contact with the robot";
      $("banner-text").textContent = "Reconnecting by itself… If the arm is moving, use its own stop button.";
      $("banner-reset").hidden = true;
      return;
    }
    $("banner-reset").hidden = false;
    if (status && status.state === "estopped") {
      banner.hidden = false;
      $("banner-title").textContent = "EMERGENCY STOP: the arm is stopped";
      // What comes after the reset depends on the job (the spoon home on go, a held cup back on cancel):
      // "It waits for" says it then.
      $("banner-text").textContent = "Check the person and the arm, then press Reset. " +
        "The robot then says what it waits for.";
    } else if (status && status.state === "fault") {
      banner.hidden = false;
      banner.classList.add("fault");
      $("banner-title").textContent = "Stopped by a fault";
      const fault = String(status.fault || "The robot stopped itself.");
      $("banner-text").textContent = fault + (/[.!?]$/.test(fault) ? "" : ".") +
        " Check the person and the arm, then press Reset.";
    } else {
      banner.hidden = true;
    }
  }

  async function refreshStatus() {
    try {
      const fresh = await api("GET", "/status");
      status = fresh;
      renderStatus();
      if (fresh.meal && fresh.meal.meal_id !== mealId) await loadMeal(fresh.meal.meal_id, true);
    } catch (err) {
      if (err.status !== 401) console.warn("status", err);
    }
  }

  function scheduleStatus() {
    clearTimeout(statusTimer);
    statusTimer = setTimeout(refreshStatus, 150);
  }

  // ---------------------------------------------------------------- cameras

  // The streams wait for the page's load event: an endless MJPEG response begun before it would
  // hold the page "loading" for good (the tab's spinner, and anything that waits for load).
  function startStreams() {
    if (document.readyState !== "complete") {
      window.addEventListener("load", startStreams, { once: true });
      return;
    }
    const stamp = Date.now(); // a new URL, so the browser opens a new stream after a reconnect
    $("scene-img").src = withToken(`${API}/cameras/scene/stream?overlay=true&t=${stamp}`);
    $("spoon-img").src = withToken(`${API}/cameras/spoon/stream?overlay=true&t=${stamp}`);
  }

  // The workspace camera only where the robot has one (a robot without shows no empty picture).
  function startWorkspaceStream() {
    if (document.readyState !== "complete") {
      window.addEventListener("load", startWorkspaceStream, { once: true });
      return;
    }
    const cameras = (status && status.health && status.health.cameras) || {};
    const has = Object.prototype.hasOwnProperty.call(cameras, "workspace");
    document.querySelector(".workspace").hidden = !has;
    if (has) {
      $("workspace-img").src = withToken(`${API}/cameras/workspace/stream?t=${Date.now()}`);
      checkWorkspaceFrame();
    }
  }

  // The workspace camera is off unless a flow looks at the table: say so rather than show a black box.
  async function checkWorkspaceFrame() {
    try {
      const response = await fetch(withToken(`${API}/cameras/workspace/latest.jpg`), { method: "GET", headers: authHeaders(false) });
      $("workspace-note").hidden = response.ok;
    } catch (err) {
      $("workspace-note").hidden = false;
    }
  }
  $("workspace-img").addEventListener("load", () => drawObjects());

  function onPerception(data) {
    if (data.sensor === "spoon") {
      const verdict = data.empty ? "empty" : data.enough ? "enough food" : "too little food";
      const fill = data.fill_ratio == null ? "" : `${Math.round(100 * data.fill_ratio)} % full, `;
      $("spoon-line").textContent = `${fill}about ${Number(data.estimated_grams).toFixed(1)} g: ${verdict}`;
    } else if (data.sensor === "scene" && !data.found) {
      $("mouth-line").textContent = "no face in view";
    } else if (data.sensor === "workspace") {
      $("workspace-note").hidden = true; // a frame was seen; the status brings its objects
      scheduleStatus();
    }
  }

  // ---------------------------------------------------------------- bite chart and history

  function svg(name, attrs, parent) {
    const el = document.createElementNS(SVG_NS, name);
    Object.entries(attrs).forEach(([k, v]) => el.setAttribute(k, v));
    if (parent) parent.appendChild(el);
    return el;
  }

  function drawChart() {
    const chart = $("bite-chart");
    Array.from(chart.children).forEach((c) => { if (c.tagName !== "title") c.remove(); });
    const W = 600, H = 220, left = 42, right = 10, top = 12, bottom = 30;
    const grams = bites.map((b) => Number(b.estimated_grams) || 0);
    const maxG = Math.max(6, ...grams) * 1.15;
    const plotW = W - left - right, plotH = H - top - bottom;
    const y = (g) => top + plotH - (g / maxG) * plotH;
    for (let g = 0; g <= maxG; g += maxG > 20 ? 5 : 2) {
      svg("line", { class: "grid", x1: left, x2: W - right, y1: y(g), y2: y(g) }, chart);
      svg("text", { x: left - 6, y: y(g) + 4, "text-anchor": "end" }, chart).textContent = String(g);
    }
    svg("line", { class: "axis", x1: left, x2: left, y1: top, y2: top + plotH }, chart);
    svg("line", { class: "axis", x1: left, x2: W - right, y1: top + plotH, y2: top + plotH }, chart);
    svg("text", { x: 4, y: top + 10 }, chart).textContent = "g";
    const n = Math.max(bites.length, 1);
    const slot = plotW / Math.max(n, 8);
    const barW = Math.min(40, slot * 0.7);
    bites.forEach((bite, i) => {
      const taken = bite.result === "taken";
      const g = taken ? Number(bite.estimated_grams) || 0 : 0;
      const x = left + slot * i + (slot - barW) / 2;
      const h = taken ? Math.max(2, top + plotH - y(g)) : 4;
      const bar = svg("rect", {
        class: "bite-bar " + (taken ? "taken" : "missed"), x, y: top + plotH - h, width: barW, height: h,
        "data-bite": bite.bite_index,
      }, chart);
      const rescoops = Number(bite.rescoops) || 0;
      if (bite.bowl) bar.setAttribute("data-bowl", bite.bowl);
      svg("title", {}, bar).textContent =
        `Bite ${bite.bite_index}${fromBowl(bite)}: ${taken ? g.toFixed(1) + " g" : bite.result}, ` +
        `${rescoops} re-scoop(s)`;
      for (let r = 0; r < rescoops; r++) {
        svg("circle", { class: "rescoop-dot", cx: x + barW / 2, cy: top + plotH - h - 7 - r * 10, r: 4 }, chart);
      }
      svg("text", { x: x + barW / 2, y: H - 16, "text-anchor": "middle" }, chart).textContent =
        String(bite.bite_index);
      // Which food each bite was (a meal may scoop from a second bowl): under its number.
      if (bite.food) {
        svg("text", { class: "bite-food", x: x + barW / 2, y: H - 3, "text-anchor": "middle" }, chart)
          .textContent = bite.food.length > 9 ? bite.food.slice(0, 8) + "…" : bite.food;
      }
    });
    const taken = bites.filter((b) => b.result === "taken");
    const total = taken.reduce((s, b) => s + (Number(b.estimated_grams) || 0), 0);
    const rescoops = bites.reduce((s, b) => s + (Number(b.rescoops) || 0), 0);
    $("bites-title").textContent = mealIsCurrent ? "This meal" : mealId ? "Last meal" : "This meal";
    $("bite-summary").textContent = bites.length
      ? `${taken.length} of ${bites.length} bites taken, about ${total.toFixed(1)} g, ` +
        `${rescoops} re-scoop(s)${bowlCounts(bites)}`
      : "No bites yet.";
  }

  // " from the bowl of peas (peas)": where a bite came from, for its tooltip.
  function fromBowl(bite) {
    if (!bite.bowl && !bite.food) return "";
    const food = bite.food && bite.food !== bite.bowl ? ` (${bite.food})` : "";
    return ` from ${bite.bowl ? "the " + bite.bowl : "the bowl"}${food}`;
  }

  // " · rice bowl: 2, bowl of peas: 1": bites per bowl, when the meal's bites say which.
  function bowlCounts(list) {
    const counts = new Map();
    list.forEach((b) => {
      const name = b.bowl || b.food;
      if (name) counts.set(name, (counts.get(name) || 0) + 1);
    });
    if (!counts.size) return "";
    return " · " + Array.from(counts, ([name, n]) => `${name}: ${n}`).join(", ");
  }

  async function loadMeal(id, current) {
    mealId = id;
    mealIsCurrent = current;
    try {
      const meal = await api("GET", "/meals/" + encodeURIComponent(id));
      if (mealId === id) bites = meal.bites || [];
    } catch (err) {
      bites = []; // a meal that just started may not be in the log yet
    }
    drawChart();
  }

  // Sips and hand-overs of every flow, each with the command that asked for it (its source and id).
  async function loadResults() {
    try {
      const [sips, handovers] = await Promise.all([api("GET", "/sips?limit=10"), api("GET", "/handovers?limit=10")]);
      const rows = sips.items.map((r) => ({ r, sip: true })).concat(handovers.items.map((r) => ({ r, sip: false })))
        .sort((a, b) => b.r.wall_time - a.r.wall_time).slice(0, 12);
      const body = $("results-body");
      body.replaceChildren();
      rows.forEach(({ r, sip }) => {
        const tr = document.createElement("tr");
        tr.className = sip ? "sip-row" : "handover-row";
        const when = new Date(r.wall_time * 1000).toLocaleTimeString();
        const which = sip ? `${number(r.ml, 1)} ml` : (r.object || r.name || "?");
        const success = r.success != null ? r.success : r.handed_over;
        const result = sip ? (r.result === "cancelled" ? "cancelled, " : "") + `${number(r.spilled_ml, 1)} ml spilled`
          : success === true ? "handed over"
            : spaced(r.result || "not handed over") + (r.reason ? `: ${r.reason}` : "");
        const asked = (r.source || "?") + (r.command_id != null ? ` (command ${r.command_id})` : "");
        [when, sip ? "Sip" : "Hand-over", which, result, asked].forEach((text) => {
          const td = document.createElement("td");
          td.textContent = text;
          tr.appendChild(td);
        });
        body.appendChild(tr);
      });
      $("results-empty").hidden = rows.length > 0;
    } catch (err) {
      if (err.status !== 401) console.warn("results", err);
    }
  }

  let resultsTimer = null;
  function scheduleResults() {
    clearTimeout(resultsTimer);
    resultsTimer = setTimeout(loadResults, 500); // the log writes on its own thread; give it a moment
  }

  async function loadHistory() {
    try {
      const page = await api("GET", "/meals?limit=8");
      const body = $("history-body");
      body.replaceChildren();
      page.items.forEach((m) => {
        const tr = document.createElement("tr");
        const started = new Date(m.started_at * 1000).toLocaleString();
        const ended = m.status === "open" ? "still open" : m.status === "interrupted" ? "interrupted" :
          (m.end_reason || "ended");
        [started, m.food || "", String(m.bites_taken), Number(m.grams_estimated).toFixed(1),
          String(m.rescoops), ended].forEach((text) => {
          const td = document.createElement("td");
          td.textContent = text;
          tr.appendChild(td);
        });
        body.appendChild(tr);
      });
      if (!mealId && page.items.length) await loadMeal(page.items[0].id, page.items[0].status === "open");
    } catch (err) {
      if (err.status !== 401) console.warn("history", err);
    }
  }

  let historyTimer = null;
  function scheduleHistory() {
    clearTimeout(historyTimer);
    historyTimer = setTimeout(loadHistory, 500); // the log writes on its own thread; give it a moment
  }

  function onBite(data) {
    if (data.meal_id !== mealId) {
      mealId = data.meal_id;
      mealIsCurrent = true;
      bites = [];
    }
    bites = bites.filter((b) => b.bite_index !== data.bite_index).concat([data]);
    drawChart();
  }

  function onMeal(data) {
    if (data.action === "started") {
      mealId = data.meal_id;
      mealIsCurrent = true;
      bites = [];
      drawChart();
    } else if (data.action === "ended") {
      mealIsCurrent = false;
      drawChart();
    }
    scheduleHistory();
  }

  // ---------------------------------------------------------------- settings and profiles

  const LABELS = {
    autonomy: "Autonomy", auto_continue_s: "Auto-continue after (s)", max_rescoops: "Re-scoops at most",
    spoon_threshold: "Spoon threshold (correlation)", distance_to_mouth_m: "Distance to the mouth (m)",
    stand_off_m: "Stand-off in front of the face (m)", speed_far_mps: "Speed away from the face (m/s)",
    speed_near_mps: "Speed at the face (m/s)", near_face_m: "Slow down within (m)",
    scoop_policy: "Where to scoop", scoop_speed_factor: "Scoop replay speed (× demo)",
    bite_timeout_s: "Bite timeout (s)", portion: "Portion control", bite_grams: "Bite size (g)",
    portion_speed_mps: "Portion scoop speed (m/s)", spoon_tilt: "Spoon tilt at the mouth",
    spoon_tilt_after_s: "Tilt the spoon after (s)", spoon_tilt_deg: "Spoon tilt (degrees)",
    drink_tilt_step_deg: "Cup tilt per go (degrees)", drink_tilt_max_deg: "Cup tilt at most (degrees)",
  };

  function resolve(schema, node) {
    if (node && node.$ref) return resolve(schema, schema.components.schemas[node.$ref.split("/").pop()]);
    if (node && node.allOf && node.allOf.length === 1) return resolve(schema, node.allOf[0]);
    return node;
  }

  async function loadSettingsSchema() {
    const openapi = await fetch("/openapi.json").then((r) => r.json());
    const model = openapi.components.schemas.MealSettings;
    settingsSchema = Object.entries(model.properties).map(([name, prop]) => [name, resolve(openapi, prop)]);
    buildSettingsForm();
  }

  function buildSettingsForm() {
    const fields = $("settings-fields");
    fields.replaceChildren();
    settingsSchema.forEach(([name, prop]) => {
      const row = document.createElement("div");
      row.className = "setting";
      const label = document.createElement("label");
      label.htmlFor = "set-" + name;
      label.textContent = LABELS[name] || prop.title || name;
      let input;
      if (prop.enum) {
        input = document.createElement("select");
        prop.enum.forEach((v) => {
          const o = document.createElement("option");
          o.value = v;
          o.textContent = v;
          input.appendChild(o);
        });
      } else {
        input = document.createElement("input");
        input.type = "number";
        if (prop.minimum !== undefined) input.min = prop.minimum;
        if (prop.exclusiveMinimum !== undefined) input.min = prop.exclusiveMinimum;
        if (prop.maximum !== undefined) input.max = prop.maximum;
        input.step = prop.type === "integer" ? "1" : "any";
      }
      input.id = "set-" + name;
      input.name = name;
      input.dataset.kind = prop.enum ? "enum" : prop.type;
      input.addEventListener("input", () => { settingsDirty = true; });
      const help = document.createElement("p");
      help.className = "help";
      help.textContent = prop.description || "";
      const error = document.createElement("p");
      error.className = "error";
      error.id = "err-" + name;
      row.append(label, input, help, error);
      fields.appendChild(row);
    });
    fillSettings();
  }

  function fillSettings() {
    if (!settings || !settingsSchema || settingsDirty) return;
    settingsSchema.forEach(([name]) => {
      const input = $("set-" + name);
      if (input && settings[name] !== undefined) input.value = settings[name];
    });
  }

  function formChanges() {
    const changes = {};
    settingsSchema.forEach(([name]) => {
      const input = $("set-" + name);
      const raw = input.value;
      let value = raw;
      if (input.dataset.kind === "integer") value = parseInt(raw, 10);
      else if (input.dataset.kind === "number") value = parseFloat(raw);
      if (settings && settings[name] !== value && raw !== "") changes[name] = value;
    });
    return changes;
  }

  function showSettingsErrors(err) {
    document.querySelectorAll(".setting .error").forEach((e) => { e.textContent = ""; });
    const details = (err.body && err.body.details) || [];
    details.forEach((d) => {
      const el = $("err-" + d.loc[0]);
      if (el) el.textContent = d.message;
    });
    $("settings-message").textContent = err.message;
  }

  $("settings-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    try {
      const answer = await api("PATCH", "/settings", formChanges());
      settings = answer.settings;
      settingsDirty = false;
      fillSettings();
      document.querySelectorAll(".setting .error").forEach((el) => { el.textContent = ""; });
      $("settings-message").textContent = "Settings applied" + (answer.profile ? ` and saved to ${answer.profile}` : "");
    } catch (err) {
      showSettingsErrors(err);
    }
  });

  function renderLock() {
    const locked = Boolean(status && (status.busy || status.moving));
    $("settings-fields").disabled = locked;
    $("settings-apply").disabled = locked;
    $("profile-switch").disabled = locked;
    $("settings-lock").hidden = !locked;
  }

  async function loadProfiles() {
    try {
      const answer = await api("GET", "/profiles");
      const select = $("profile-select");
      select.replaceChildren();
      const none = document.createElement("option");
      none.value = "";
      none.textContent = answer.items.length ? "(choose a profile)" : "(no profiles yet)";
      select.appendChild(none);
      answer.items.forEach((p) => {
        const o = document.createElement("option");
        o.value = p.name;
        o.textContent = p.name + (p.active ? " (active)" : "");
        o.selected = p.active;
        select.appendChild(o);
      });
    } catch (err) {
      if (err.status !== 401) console.warn("profiles", err);
    }
  }

  $("profile-switch").addEventListener("click", async () => {
    const name = $("profile-select").value;
    if (!name) return;
    try {
      const answer = await api("POST", `/profiles/${encodeURIComponent(name)}/activate`);
      settings = answer.settings;
      settingsDirty = false;
      fillSettings();
      $("settings-message").textContent = `Profile ${name} in force`;
      loadProfiles();
      scheduleStatus();
    } catch (err) {
      $("settings-message").textContent = err.message;
    }
  });

  $("profile-save").addEventListener("click", async () => {
    const name = $("profile-name").value.trim();
    if (!name) { $("profile-name").focus(); return; }
    try {
      await api("PUT", `/profiles/${encodeURIComponent(name)}`, { settings: formChanges() });
      $("settings-message").textContent = `Saved as ${name}`;
      loadProfiles();
    } catch (err) {
      showSettingsErrors(err);
    }
  });

  $("profile-delete").addEventListener("click", async () => {
    const name = $("profile-select").value;
    if (!name || !window.confirm(`Delete the profile ${name}?`)) return;
    try {
      await api("DELETE", `/profiles/${encodeURIComponent(name)}`);
      $("settings-message").textContent = `Deleted ${name}`;
      loadProfiles();
      scheduleStatus();
    } catch (err) {
      $("settings-message").textContent = err.message;
    }
  });

  // ---------------------------------------------------------------- the event stream

  function onSnapshot(frame) {
    status = frame.status;
    settings = frame.settings;
    renderStatus();
    fillSettings();
    const spoon = frame.last && frame.last.perception;
    if (spoon && spoon.data.sensor === "spoon") onPerception(spoon.data);
    if (status.meal) loadMeal(status.meal.meal_id, true);
    startWorkspaceStream();
    loadHistory();
    loadResults();
    loadProfiles();
  }

  function onEvent(event) {
    const data = event.data || {};
    switch (event.kind) {
      case "state":
        applyState({
          state: data.state, description: data.description, moving: data.moving,
          // a state event says "moving"; the status that follows says "busy" (the spoon check too)
          busy: data.busy !== undefined ? data.busy : data.moving,
          waiting_for: data.waiting_for, pending: data.pending,
        });
        scheduleStatus();
        break;
      case "bite": onBite(data); scheduleStatus(); scheduleHistory(); break;
      case "meal": onMeal(data); scheduleStatus(); break;
      case "perception": onPerception(data); break;
      case "settings": settings = data.settings; fillSettings(); scheduleStatus(); break;
      case "fault": onFaultEvent(data); scheduleStatus(); break;
      case "speech": scheduleStatus(); break;
      case "sip": case "handover": scheduleStatus(); scheduleResults(); break;
      case "tool": onTool(data); scheduleStatus(); break;
      default: break;
    }
  }

  function setConnection(up, text) {
    const el = $("connection");
    el.textContent = text;
    el.classList.toggle("up", up);
    el.classList.toggle("down", !up);
  }

  function connect() {
    const scheme = location.protocol === "https:" ? "wss:" : "ws:";
    const socket = new WebSocket(withToken(`${scheme}//${location.host}${API}/ws`));
    ws = socket;
    socket.addEventListener("open", () => {
      retryMs = 500;
      setConnection(true, "connected");
      startStreams();
    });
    socket.addEventListener("message", (msg) => {
      const frame = JSON.parse(msg.data);
      if (frame.type === "snapshot") onSnapshot(frame);
      else if (frame.type === "event") onEvent(frame);
      else if (frame.type === "error" && (frame.code === "unauthorized" || frame.code === "forbidden")) askForToken();
    });
    socket.addEventListener("close", () => {
      if (ws !== socket) return;
      ws = null;
      setConnection(false, "reconnecting…");
      renderBanner();
      setTimeout(connect, retryMs);
      retryMs = Math.min(5000, retryMs * 2);
    });
  }

  drawChart();
  loadSettingsSchema().catch((err) => console.warn("settings schema", err));
  connect();
  renderBanner();
})();
