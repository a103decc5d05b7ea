// The page: load a case, edit it, see it re-simulated, fit it to its evidence.

import * as api from "./api.js";
import { buildEditor, clearFieldError, setFieldError } from "./editor.js";
import { Scene, VEHICLE_COLOURS } from "./scene.js";
import { initUncertainty, uncertaintyCaseChanged } from "./uncertainty.js";
import { fmt, paramToDisplay, paramUnit, setSystem, toDisplay, unit } from "./units.js";

/** Edits are sent to /v1/simulate once the user pauses this long, ms. */
const SIMULATE_DEBOUNCE_MS = 250;

const $ = (id) => document.getElementById(id);

const state = {
  caseDoc: null,
  result: null,
  source: "",
  simTimer: null,
  simAbort: null,
  simSeq: 0,
  fit: null, // { id, abort, report }
  limits: null, // GET /v1/limits: the editor's ranges and the defaults
};

/** The server's ranges and defaults, fetched once (it needs the token when the server has one). */
async function ensureLimits() {
  state.limits ??= await api.getLimits();
  return state.limits;
}

/** A case's `fit.max_evaluations`, or the server's default when absent. */
const maxEvaluations = (caseDoc) => caseDoc?.fit?.max_evaluations ?? state.limits.fit.max_evaluations.default;

const scene = new Scene($("scene"));

// --- errors ------------------------------------------------------------------------------------

function clearErrors() {
  const general = $("general-errors");
  general.replaceChildren();
  general.hidden = true;
  document.querySelectorAll(".field.invalid").forEach(clearFieldError);
}

function showGeneral(lines) {
  const general = $("general-errors");
  for (const line of lines) {
    const p = document.createElement("p");
    p.textContent = line;
    general.append(p);
  }
  general.hidden = general.childElementCount === 0;
}

/** Show an error: each `errors[]` entry next to the field its pointer names, the rest on top. */
function showError(e, context) {
  if (e?.name === "AbortError") return;
  const problem = e?.problem;
  if (e?.status === 401) {
    showGeneral([`${context}: the server needs an API token — enter it at the top of the page.`]);
    $("token").focus();
    return;
  }
  const unplaced = [];
  const fields = [...document.querySelectorAll(".field[data-pointer]")];
  for (const item of problem?.errors ?? []) {
    // The field with the longest pointer that is the error's pointer or a parent of it.
    let best = null;
    for (const f of fields) {
      const p = f.dataset.pointer;
      if ((item.pointer === p || item.pointer.startsWith(`${p}/`)) && (!best || p.length > best.dataset.pointer.length)) best = f;
    }
    if (best) setFieldError(best, item.detail);
    else unplaced.push(`${item.pointer || "/"}: ${item.detail}`);
  }
  if (!problem?.errors?.length) unplaced.unshift(`${context}: ${problem?.detail ?? e?.message ?? String(e)}`);
  else if (unplaced.length) unplaced.unshift(`${context}: ${problem.detail}`);
  showGeneral(unplaced);
}

// --- the case ----------------------------------------------------------------------------------

function loadCase(caseDoc, source, result = null) {
  if (!caseDoc || typeof caseDoc !== "object" || !Array.isArray(caseDoc.vehicles) || !Array.isArray(caseDoc.motion)) {
    showGeneral([`${source}: not a crashfit.case/1 document (it needs "vehicles" and "motion" lists)`]);
    return;
  }
  clearTimeout(state.simTimer);
  state.simAbort?.abort();
  clearErrors();
  state.caseDoc = structuredClone(caseDoc);
  state.source = source;
  state.result = result;
  const name = $("case-name");
  name.textContent = caseDoc.name ? `${caseDoc.name}` : "(unnamed case)";
  name.dataset.source = source;
  name.dataset.loads = String(Number(name.dataset.loads ?? 0) + 1);
  buildEditor($("editor"), $("fit-settings"), state.caseDoc, scheduleSimulate, state.limits);
  updateFitAvailability();
  uncertaintyCaseChanged(state.caseDoc);
  renderLegend();
  if (result) {
    renderResult({ fit: true });
  } else {
    scene.render(state.caseDoc, null, { fit: true });
    simulateNow({ fit: true });
  }
}

function scheduleSimulate() {
  clearTimeout(state.simTimer);
  $("sim-status").textContent = "editing…";
  state.simTimer = setTimeout(() => simulateNow(), SIMULATE_DEBOUNCE_MS);
}

async function simulateNow({ fit = false } = {}) {
  state.simAbort?.abort();
  const abort = new AbortController();
  state.simAbort = abort;
  const seq = ++state.simSeq;
  $("sim-status").textContent = "simulating…";
  $("scene").dataset.simulation = "running";
  try {
    const result = await api.simulate(state.caseDoc, abort.signal);
    if (seq !== state.simSeq) return;
    clearErrors();
    state.result = result;
    renderResult({ fit });
  } catch (e) {
    if (e.name === "AbortError" || seq !== state.simSeq) return;
    clearErrors();
    showError(e, "Simulation");
    $("sim-status").textContent = "the case could not be simulated";
    $("scene").dataset.simulation = "failed";
  }
}

function renderResult({ fit = false } = {}) {
  scene.render(state.caseDoc, state.result, { fit });
  renderSummary();
  $("sim-status").textContent = "up to date";
  $("scene").dataset.simulation = "done";
  $("scene").dataset.seq = String(state.simSeq);
}

function renderLegend() {
  const legend = $("legend");
  legend.replaceChildren();
  const item = (cls, text, colour) => {
    const li = document.createElement("li");
    const key = document.createElement("span");
    key.className = `key ${cls}`;
    key.setAttribute("aria-hidden", "true");
    if (colour) key.style.borderColor = colour;
    li.append(key, text);
    legend.append(li);
  };
  state.caseDoc.vehicles.forEach((v, i) => item("sim", `${v.id} (simulated: outlines every 0.3 s, CG path, tyre marks)`, VEHICLE_COLOURS[i % VEHICLE_COLOURS.length]));
  if (state.caseDoc.evidence) item("evidence", "evidence (rest and intermediate poses, tyre marks)");
  if (state.caseDoc.collision) item("poi", "collision point");
}

function cell(row, text, attrs = {}) {
  const td = document.createElement("td");
  td.textContent = text;
  for (const [k, v] of Object.entries(attrs)) td.setAttribute(k, String(v));
  row.append(td);
  return td;
}

function renderSummary() {
  const body = $("sim-summary").querySelector("tbody");
  body.replaceChildren();
  const L = unit("length");
  const V = unit("speed");
  for (const run of state.result?.vehicles ?? []) {
    const tr = document.createElement("tr");
    tr.dataset.vehicle = run.vehicle;
    const th = document.createElement("th");
    th.scope = "row";
    th.textContent = run.vehicle;
    tr.append(th);
    cell(tr, `${fmt(toDisplay("length", run.rest.position_m[0]))} ${L}`, { "data-field": "rest-x" });
    cell(tr, `${fmt(toDisplay("length", run.rest.position_m[1]))} ${L}`, { "data-field": "rest-y" });
    cell(tr, `${fmt(run.rest.heading_deg, 1)}°`, { "data-field": "rest-heading" });
    cell(tr, `${fmt(run.rest.time_s)} s${run.rest_reached ? "" : " (still moving)"}`);
    cell(tr, `${fmt(toDisplay("length", run.travel_m), 1)} ${L}`);
    cell(tr, `${fmt(run.rotation_deg, 1)}°`);
    cell(tr, `${fmt(toDisplay("speed", run.initial_speed_mps), 1)} ${V}`);
    body.append(tr);
  }
  const warnings = $("sim-warnings");
  warnings.replaceChildren();
  const all = [...(state.result?.warnings ?? []), ...(state.result?.vehicles ?? []).flatMap((v) => v.warnings.map((w) => `${v.vehicle}: ${w}`))];
  for (const w of all) {
    const li = document.createElement("li");
    li.textContent = `warning: ${w.replaceAll("_", " ")}`;
    warnings.append(li);
  }
}

// --- loading -----------------------------------------------------------------------------------

async function loadFixtureList() {
  const select = $("fixture-select");
  try {
    await ensureLimits();
    const items = await api.listFixtures();
    select.replaceChildren();
    for (const f of items) {
      const o = document.createElement("option");
      o.value = f.name;
      const tags = [f.vehicles === 2 ? "collision" : "run-out", f.has_evidence ? "evidence" : null, f.has_fit ? "fit" : null].filter(Boolean);
      o.textContent = `${f.name} — ${tags.join(", ")}`;
      o.title = f.title;
      select.append(o);
    }
    if (items.length && !state.caseDoc) await loadFixture(items[0].name);
  } catch (e) {
    showError(e, "Listing the example cases");
  }
}

async function loadFixture(name) {
  try {
    loadCase(await api.getFixture(name), `fixture:${name}`);
  } catch (e) {
    showError(e, `Loading ${name}`);
  }
}

function loadFile(file) {
  const reader = new FileReader();
  reader.onload = async () => {
    let doc;
    try {
      doc = JSON.parse(String(reader.result));
    } catch (e) {
      clearErrors();
      showGeneral([`${file.name} is not valid JSON: ${e.message}`]);
      return;
    }
    try {
      await ensureLimits();
    } catch (e) {
      clearErrors();
      showError(e, `Opening ${file.name}`);
      return;
    }
    // A saved fit report opens as its fitted case and result.
    if (doc?.format === "crashfit.fit/1" && doc.case) loadCase(doc.case, `file:${file.name}`, doc.result ?? null);
    else loadCase(doc, `file:${file.name}`);
  };
  reader.onerror = () => showGeneral([`${file.name} could not be read`]);
  reader.readAsText(file);
}

// --- fitting -----------------------------------------------------------------------------------

function updateFitAvailability() {
  const c = state.caseDoc;
  const running = state.fit && !state.fit.finished;
  const ready = Boolean(c?.fit && c?.evidence);
  $("fit-start").disabled = !ready || running;
  $("fit-hint").textContent = ready
    ? "The fit varies the case's fit.vary parameters to match its evidence. Keep the budget small for a quick answer."
    : "This case has no fit block and evidence; load a case with both (e.g. flagship_scene) to fit.";
}

function showProgress(event) {
  const p = event.progress;
  const status = $("fit-status");
  status.textContent = event.status;
  status.dataset.status = event.status;
  const max = state.fit?.maxEvaluations ?? maxEvaluations(state.caseDoc);
  if (p) {
    const bar = $("fit-progress");
    bar.max = max;
    bar.value = Math.min(max, p.evaluations);
    bar.textContent = `${p.evaluations} of at most ${max}`;
    $("fit-evaluations").textContent = `${p.evaluations} of at most ${max}`;
    $("fit-best-error").textContent = `${fmt(p.best_error_percent, 3)} %`;
    $("fit-stage").textContent = p.stage;
  }
}

async function startFit() {
  if (!state.caseDoc) return;
  clearErrors();
  state.fit?.abort.abort();
  $("fit-result").hidden = true;
  const submitted = structuredClone(state.caseDoc);
  let fit;
  try {
    fit = await api.createFit(submitted);
  } catch (e) {
    showError(e, "Starting the fit");
    return;
  }
  const abort = new AbortController();
  state.fit = { id: fit.id, abort, finished: false, maxEvaluations: maxEvaluations(submitted) };
  $("fit-id").textContent = fit.id;
  $("fit-progress").value = 0;
  showProgress(fit);
  $("fit-cancel").disabled = false;
  updateFitAvailability();
  try {
    await api.followFit(fit.id, (_name, event) => showProgress(event), abort.signal);
    await finishFit(fit.id);
  } catch (e) {
    showError(e, "Following the fit");
  } finally {
    if (state.fit?.id === fit.id) {
      state.fit.finished = true;
      $("fit-cancel").disabled = true;
      updateFitAvailability();
    }
  }
}

async function cancelFit() {
  if (!state.fit) return;
  $("fit-cancel").disabled = true;
  try {
    await api.cancelFit(state.fit.id);
  } catch (e) {
    // A fit that finished meanwhile answers 409: its report arrives anyway.
    if (e.status !== 409) showError(e, "Cancelling the fit");
  }
}

async function finishFit(id) {
  const fit = await api.getFit(id);
  showProgress(fit);
  if (!fit.report) {
    showGeneral([`The fit ended ${fit.status}${fit.detail ? `: ${fit.detail}` : ""} without a report.`]);
    return;
  }
  state.fit.report = fit.report;
  // The last progress snapshot may predate the final evaluations: the report has the count.
  const max = fit.report.case.fit?.max_evaluations ?? state.fit.maxEvaluations;
  $("fit-evaluations").textContent = `${fit.report.evaluations} of at most ${max}`;
  $("fit-best-error").textContent = `${fmt(fit.report.error_percent, 3)} %`;
  $("fit-progress").value = Math.min($("fit-progress").max, fit.report.evaluations);
  renderReport(fit.report);
  // Show the fitted scene: the fitted case becomes the working case, with its result.
  loadCase(fit.report.case, `fit:${id}`, fit.report.result);
}

const PARAM_LABELS = {
  speed_mps: "speed",
  course_deg: "course",
  yaw_rate_dps: "yaw rate",
  restitution: "restitution",
  impulse_ratio: "impulse ratio",
  collision_point_offset_m: "impulse point offset",
  normal_deg: "contact normal",
  steering_wheel_deg: "steering angle",
  steering_rise_s: "steering rise time",
  brake_factor: "brake factor",
};

function paramName(p) {
  return [PARAM_LABELS[p.param] ?? p.param.replaceAll("_", " "), p.vehicle, p.wheel?.replace("_", " ")].filter(Boolean).join(", ");
}

function shown(param, v, digits = 2) {
  return fmt(paramToDisplay(param, v), digits);
}

function renderReport(report) {
  $("fit-result").hidden = false;
  $("fit-summary").textContent = `Best error ${fmt(report.error_percent, 3)} % after ${report.evaluations} evaluations in ${fmt(report.elapsed_s, 1)} s (stopped: ${report.stopped.replaceAll("_", " ")}); near-optimal: within ${report.near_optimal.within_percent} percentage points, ${report.near_optimal.evaluations} evaluations.`;
  const pbody = $("fit-params").querySelector("tbody");
  pbody.replaceChildren();
  for (const p of report.params) {
    const range = report.near_optimal.ranges.find((r) => r.param === p.param && (r.vehicle ?? null) === (p.vehicle ?? null) && (r.wheel ?? null) === (p.wheel ?? null));
    const u = paramUnit(p.param);
    const tr = document.createElement("tr");
    tr.dataset.param = p.param;
    if (p.vehicle) tr.dataset.vehicle = p.vehicle;
    if (p.wheel) tr.dataset.wheel = p.wheel;
    const th = document.createElement("th");
    th.scope = "row";
    th.textContent = paramName(p);
    tr.append(th);
    cell(tr, `${shown(p.param, p.value)} ${u}${p.at_bound ? " (at a bound: widen it)" : ""}`, { "data-field": "value", "data-value": p.value });
    cell(tr, range ? `${shown(p.param, range.min)} – ${shown(p.param, range.max)} ${u}` : "–", { "data-field": "range" });
    cell(tr, `${shown(p.param, p.min)} – ${shown(p.param, p.max)} ${u}`);
    pbody.append(tr);
  }
  const rbody = $("fit-residuals").querySelector("tbody");
  rbody.replaceChildren();
  const L = unit("length");
  for (const r of report.residuals) {
    const tr = document.createElement("tr");
    tr.dataset.kind = r.kind;
    const th = document.createElement("th");
    th.scope = "row";
    th.textContent = `${r.kind.replaceAll("_", " ")} ${r.index + 1}${r.vehicle ? ` (${r.vehicle})` : ""}`;
    tr.append(th);
    cell(tr, r.component.replaceAll("_", " "));
    let residual = "–";
    if (r.distance_m !== undefined) residual = `${fmt(toDisplay("length", r.distance_m))} ${L}`;
    else if (r.heading_deg !== undefined) residual = `${fmt(r.heading_deg, 1)}°`;
    else if (r.rms_m !== undefined) residual = `RMS ${fmt(toDisplay("length", r.rms_m))} ${L}${r.wheel ? ` to ${r.matched_vehicle ?? ""} ${r.wheel.replace("_", " ")}` : ""}`;
    else if (r.simulated !== undefined) residual = `${fmt(toDisplay("speed", r.simulated), 1)} vs ${fmt(toDisplay("speed", r.target), 1)} ${unit("speed")}`;
    cell(tr, residual);
    cell(tr, fmt(r.error, 4));
    cell(tr, fmt(r.weight, 2));
    cell(tr, `${fmt(r.contribution_percent, 3)} %`);
    rbody.append(tr);
  }
}

function download(filename, doc) {
  const blob = new Blob([`${JSON.stringify(doc, null, 2)}\n`], { type: "application/json" });
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

const slug = (s) => (s || "case").toLowerCase().replace(/[^a-z0-9]+/g, "-").replace(/^-|-$/g, "").slice(0, 40) || "case";

// --- wiring ------------------------------------------------------------------------------------

function rerenderForUnits() {
  if (state.caseDoc) {
    const errors = [...document.querySelectorAll(".field.invalid")].length;
    buildEditor($("editor"), $("fit-settings"), state.caseDoc, scheduleSimulate, state.limits);
    if (errors) simulateNow();
  }
  scene.unitsChanged();
  renderSummary();
  if (state.fit?.report) renderReport(state.fit.report);
}

function init() {
  const saved = sessionStorage.getItem("crashfit-token") ?? "";
  $("token").value = saved;
  api.setToken(saved);
  $("token").addEventListener("change", () => {
    api.setToken($("token").value);
    sessionStorage.setItem("crashfit-token", $("token").value.trim());
    clearErrors();
    if (!$("fixture-select").options.length) loadFixtureList();
  });
  for (const radio of document.querySelectorAll("input[name=units]")) {
    radio.addEventListener("change", () => {
      if (!radio.checked) return;
      setSystem(radio.value);
      document.body.dataset.units = radio.value;
      rerenderForUnits();
    });
  }
  $("fixture-load").addEventListener("click", () => loadFixture($("fixture-select").value));
  $("case-file").addEventListener("change", (e) => {
    const file = e.target.files?.[0];
    if (file) loadFile(file);
  });
  $("zoom-in").addEventListener("click", () => scene.zoom(1.25));
  $("zoom-out").addEventListener("click", () => scene.zoom(0.8));
  $("zoom-fit").addEventListener("click", () => scene.fitToContent());
  $("fit-start").addEventListener("click", startFit);
  $("fit-cancel").addEventListener("click", cancelFit);
  $("download-working").addEventListener("click", () => state.caseDoc && download(`${slug(state.caseDoc.name)}.json`, state.caseDoc));
  $("download-fitted-case").addEventListener("click", () => state.fit?.report && download(`${slug(state.fit.report.case.name)}-fitted.json`, state.fit.report.case));
  $("download-report").addEventListener("click", () => state.fit?.report && download(`fit-${state.fit.id}.json`, state.fit.report));
  updateFitAvailability();
  initUncertainty({ currentCase: () => state.caseDoc, scene, showError, showGeneral, clearErrors });
  loadFixtureList();
}

init();
