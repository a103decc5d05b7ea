// The uncertainty run: submit the working case to /v1/uncertainties, follow its progress, then show
// each parameter's median and credible interval, a histogram of its draws, the joint scatter of
// the two impact speeds, and (on the scene diagram) the rest poses of a thinned set of draws.

import * as api from "./api.js";
import { fmt, paramToDisplay, paramUnit } from "./units.js";

const SVG = "http://www.w3.org/2000/svg";
/** Bars of each histogram. */
const BINS = 30;
const $ = (id) => document.getElementById(id);

const run = { id: null, abort: null, finished: true, report: null, maxEvaluations: 0 };
let page = null; // { currentCase, scene, showError, showGeneral, clearErrors }

function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

/** `speed_mps` → `speed`: the unit is in the values' column. */
function paramName(p) {
  const stem = p.param.replace(/_(mps|dps|deg|kgm2|kg|m|s)$/, "").replaceAll("_", " ");
  return [stem, p.vehicle, p.wheel?.replace("_", " ")].filter(Boolean).join(", ");
}

const shown = (p, v, digits = 3) => fmt(paramToDisplay(p.param, v), digits);

/** Wire the panel; `hooks` gives the page's case, scene and error display. */
export function initUncertainty(hooks) {
  page = hooks;
  $("unc-start").addEventListener("click", start);
  $("unc-cancel").addEventListener("click", cancel);
  $("unc-csv").addEventListener("click", (e) => download(e, ".csv", "csv"));
  $("unc-plot").addEventListener("click", (e) => download(e, "/plot.svg", "svg"));
  updateAvailability(page.currentCase());
}

/** A new working case: its spread no longer applies. */
export function uncertaintyCaseChanged(caseDoc) {
  if (!page) return;
  page.scene.setRestSpread(null);
  updateAvailability(caseDoc);
}

function updateAvailability(caseDoc) {
  const ready = Boolean(caseDoc?.fit && caseDoc?.evidence);
  $("unc-start").disabled = !ready || !run.finished;
  $("unc-hint").textContent = ready
    ? "Samples the posterior of the fit's parameters and the case's uncertain inputs given the evidence and its measurement σ. A larger budget gives converged intervals; a small one only a first look."
    : "This case has no fit block and evidence; load one with both (e.g. flagship_scene).";
}

function showProgress(event) {
  const p = event.progress;
  $("unc-status").textContent = event.status;
  $("unc-status").dataset.status = event.status;
  if (!p) return;
  const bar = $("unc-progress");
  bar.max = run.maxEvaluations;
  bar.value = Math.min(run.maxEvaluations, p.evaluations ?? 0);
  $("unc-phase").textContent = p.phase ?? "–";
  $("unc-evaluations").textContent = `${p.evaluations} of at most ${run.maxEvaluations}`;
  $("unc-steps").textContent = String(p.steps ?? 0);
  $("unc-acceptance").textContent = fmt(p.acceptance_rate, 2);
  $("unc-diagnostics").textContent = p.max_rhat === undefined ? "not checked yet" : `${fmt(p.max_rhat, 3)}, ${fmt(p.smallest_ess, 0)}`;
}

async function start() {
  const caseDoc = page.currentCase();
  if (!caseDoc) return;
  page.clearErrors();
  run.abort?.abort();
  $("unc-result").hidden = true;
  page.scene.setRestSpread(null);
  const submitted = structuredClone(caseDoc);
  submitted.uncertainty = {
    ...(submitted.uncertainty ?? {}),
    max_evaluations: Number($("unc-max-evaluations").value),
    time_limit_s: Number($("unc-time-limit").value),
  };
  let job;
  try {
    job = await api.createUncertainty(submitted);
  } catch (e) {
    page.showError(e, "Starting the uncertainty run");
    return;
  }
  Object.assign(run, { id: job.id, abort: new AbortController(), finished: false, report: null, maxEvaluations: submitted.uncertainty.max_evaluations });
  $("unc-id").textContent = job.id;
  $("unc-progress").value = 0;
  showProgress(job);
  $("unc-cancel").disabled = false;
  updateAvailability(caseDoc);
  try {
    await api.followUncertainty(job.id, (_name, event) => showProgress(event), run.abort.signal);
    await finish(job.id);
  } catch (e) {
    page.showError(e, "Following the uncertainty run");
  } finally {
    if (run.id === job.id) {
      run.finished = true;
      $("unc-cancel").disabled = true;
      updateAvailability(page.currentCase());
    }
  }
}

async function cancel() {
  if (!run.id) return;
  $("unc-cancel").disabled = true;
  try {
    await api.cancelUncertainty(run.id);
  } catch (e) {
    if (e.status !== 409) page.showError(e, "Cancelling the uncertainty run");
  }
}

async function finish(id) {
  const job = await api.getUncertainty(id);
  showProgress(job);
  if (!job.result) {
    page.showGeneral([`The uncertainty run ended ${job.status}${job.detail ? `: ${job.detail}` : ""} without a report.`]);
    return;
  }
  run.report = job.result;
  $("unc-evaluations").textContent = `${job.result.evaluations} of at most ${run.maxEvaluations}`;
  render(job.result);
  page.scene.setRestSpread(job.result.rest_draws ?? []);
}

/** Render the report: the interval table, the histograms and the speed–speed scatter. */
function render(report) {
  const d = report.diagnostics;
  $("unc-result").hidden = false;
  $("unc-result").dataset.met = String(d.met);
  const verdict = d.met
    ? `Converged: largest split R-hat ${fmt(d.max_rhat, 3)} (at most ${d.rhat_limit}), smallest ESS ${fmt(d.smallest_ess, 0)} (at least ${d.min_ess}).`
    : `NOT CONVERGED, so the intervals are withheld: ${d.unmet.join("; ")}. Raise the evaluation budget.`;
  $("unc-summary").textContent = `${report.walkers} walkers × ${report.steps} steps, ${report.evaluations} evaluations in ${fmt(report.elapsed_s, 1)} s (stopped: ${report.stopped.replaceAll("_", " ")}). ${verdict}`;
  const body = $("unc-params").querySelector("tbody");
  body.replaceChildren();
  const hist = $("unc-histograms");
  hist.replaceChildren();
  report.params.forEach((p, i) => {
    const u = paramUnit(p.param);
    const tr = document.createElement("tr");
    Object.assign(tr.dataset, { param: p.param, median: p.median, low: p.low, high: p.high, ...(p.vehicle ? { vehicle: p.vehicle } : {}) });
    const th = document.createElement("th");
    th.scope = "row";
    th.textContent = paramName(p);
    tr.append(th);
    const td = (text, field) => {
      const c = document.createElement("td");
      c.textContent = text;
      if (field) c.dataset.field = field;
      tr.append(c);
    };
    td(`${shown(p, p.median)} ${u}`, "median");
    td(d.met ? `${shown(p, p.low)} – ${shown(p, p.high)} ${u} (${report.credible_percent} %)` : "withheld: not converged", "interval");
    td(`${shown(p, p.sd)} ${u}`);
    td(fmt(p.rhat, 3));
    td(fmt(p.ess, 0));
    body.append(tr);
    hist.append(histogram(report, i, d.met));
  });
  scatter(report);
}

/** The draws of column `i` of the sample table. */
const column = (report, i) => report.samples.rows.map((r) => r[i]).filter(Number.isFinite);

function extent(values, extra) {
  let lo = Math.min(...values, ...extra);
  let hi = Math.max(...values, ...extra);
  if (!(hi > lo)) {
    const pad = lo === 0 ? 1 : Math.abs(lo) * 0.01;
    lo -= pad;
    hi += pad;
  }
  return [lo, hi];
}

function histogram(report, i, met) {
  const p = report.params[i];
  const values = column(report, i);
  const [lo, hi] = extent(values, [p.low, p.high, p.median]);
  const counts = new Array(BINS).fill(0);
  for (const v of values) counts[Math.min(BINS - 1, Math.max(0, Math.floor(((v - lo) / (hi - lo)) * BINS)))] += 1;
  const tallest = Math.max(1, ...counts);
  const [w, h, left, bottom, top] = [260, 150, 6, 30, 18];
  const x = (v) => left + ((v - lo) / (hi - lo)) * (w - 2 * left);
  const y = (n) => h - bottom - (n / tallest) * (h - bottom - top);
  const svg = el("svg", { class: "histogram", viewBox: `0 0 ${w} ${h}`, role: "img", "data-param": p.param, "data-vehicle": p.vehicle ?? "", "aria-label": `histogram of ${paramName(p)}` });
  if (met) el("rect", { class: "band", "data-kind": "interval", x: x(p.low), y: top, width: Math.max(1, x(p.high) - x(p.low)), height: h - bottom - top }, svg);
  counts.forEach((n, k) => {
    if (!n) return;
    const x0 = x(lo + (k * (hi - lo)) / BINS);
    const x1 = x(lo + ((k + 1) * (hi - lo)) / BINS);
    el("rect", { class: "bar", "data-kind": "bar", x: x0, y: y(n), width: Math.max(0.5, x1 - x0 - 0.5), height: h - bottom - y(n) }, svg);
  });
  if (met) for (const v of [p.low, p.high]) el("line", { class: "edge", x1: x(v), x2: x(v), y1: top, y2: h - bottom }, svg);
  el("line", { class: "median", "data-kind": "median", x1: x(p.median), x2: x(p.median), y1: top, y2: h - bottom }, svg);
  el("text", { x: left, y: 12 }, svg).textContent = paramName(p);
  const u = paramUnit(p.param);
  el("text", { x: left, y: h - 8 }, svg).textContent = `${shown(p, lo)} ${u}`;
  el("text", { x: w - left, y: h - 8, "text-anchor": "end" }, svg).textContent = `${shown(p, hi)} ${u}`;
  return svg;
}

function scatter(report) {
  const svg = $("unc-scatter");
  svg.replaceChildren();
  const speeds = report.params.map((p, i) => [p, i]).filter(([p]) => p.param === "speed_mps" && p.source === "fit");
  svg.dataset.points = "0";
  if (speeds.length < 2) {
    svg.setAttribute("aria-label", "no joint scatter: the fit varies fewer than two impact speeds");
    return;
  }
  const [[pa, a], [pb, b]] = speeds;
  const [w, h, m] = [360, 300, 36];
  svg.setAttribute("viewBox", `0 0 ${w} ${h}`);
  const rows = report.samples.rows.filter((r) => Number.isFinite(r[a]) && Number.isFinite(r[b]));
  const [xlo, xhi] = extent(rows.map((r) => r[a]), [pa.median]);
  const [ylo, yhi] = extent(rows.map((r) => r[b]), [pb.median]);
  const x = (v) => m + ((v - xlo) / (xhi - xlo)) * (w - 1.5 * m);
  const y = (v) => h - m - ((v - ylo) / (yhi - ylo)) * (h - 1.5 * m);
  el("line", { class: "axis", x1: m, x2: w - m / 2, y1: h - m, y2: h - m }, svg);
  el("line", { class: "axis", x1: m, x2: m, y1: m / 2, y2: h - m }, svg);
  for (const r of rows) el("circle", { class: "draw", "data-kind": "draw", cx: x(r[a]), cy: y(r[b]), r: 2 }, svg);
  svg.dataset.points = String(rows.length);
  const u = paramUnit("speed_mps");
  el("text", { x: w / 2, y: h - 8, "text-anchor": "middle" }, svg).textContent = `${pa.vehicle} speed ${shown(pa, xlo, 1)}–${shown(pa, xhi, 1)} ${u}`;
  el("text", { x: 10, y: 14 }, svg).textContent = `${pb.vehicle} speed ${shown(pb, ylo, 1)}–${shown(pb, yhi, 1)} ${u}`;
}

async function download(event, suffix, extension) {
  event.preventDefault();
  if (!run.id || !run.report) return;
  try {
    const { text, type } = await api.fetchText(`/v1/uncertainties/${encodeURIComponent(run.id)}${suffix}`);
    const url = URL.createObjectURL(new Blob([text], { type }));
    const a = document.createElement("a");
    a.href = url;
    a.download = `uncertainty-${run.id}.${extension}`;
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 1000);
  } catch (e) {
    page.showError(e, "Downloading");
  }
}
