// The case editor: a slider and a number field for each value a reconstructionist tunes. Every
// field knows the JSON pointer of the value it edits, so a problem+json answer can be shown next
// to it. Values are kept SI in the case; fields show display units.

import { fromDisplay, toDisplay, unit } from "./units.js";
import { VEHICLE_COLOURS } from "./scene.js";

const WHEELS = ["front_left", "front_right", "rear_left", "rear_right"];

function h(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else node.setAttribute(k, String(v));
  }
  for (const c of children) if (c) node.append(c);
  return node;
}

/** An id for the field editing `pointer` ("/motion/0/at_impact/speed_mps" → "f-motion-0-at_impact-speed_mps"). */
export function fieldId(pointer) {
  return `f${pointer.replace(/[^A-Za-z0-9_]+/g, "-")}`;
}

function round(v, step) {
  const digits = Math.max(0, Math.ceil(-Math.log10(step)));
  return Number(v.toFixed(digits));
}

/**
 * The slider's ends for a server range (`GET /v1/limits`: {min, max, min_exclusive}); an excluded
 * minimum starts the slider one step above it.
 */
function ends(range, step) {
  return { min: range.min_exclusive ? range.min + step : range.min, max: range.max };
}

/**
 * One slider + number field. `spec`: pointer, label, quantity (display conversion) or unitLabel,
 * SI min/max for the slider (from the server's limits), display step, get(caseDoc) and
 * set(caseDoc, siValue).
 */
function numberField(caseDoc, spec, onChange) {
  const id = fieldId(spec.pointer);
  const q = spec.quantity;
  const show = (si) => (q ? toDisplay(q, si) : si);
  const label = `${spec.label}${q ? ` (${unit(q)})` : spec.unitLabel ? ` (${spec.unitLabel})` : ""}`;
  const value = spec.get(caseDoc);
  const range = h("input", {
    type: "range", id: `${id}-range`, min: round(show(spec.min), spec.step), max: round(show(spec.max), spec.step), step: spec.step,
    "aria-label": `${label}, slider`, tabindex: 0,
  });
  const number = h("input", { type: "number", id, step: "any", inputmode: "decimal", "aria-describedby": `${id}-error` });
  const error = h("span", { class: "field-error", id: `${id}-error`, role: "alert" });
  const sync = (si, from) => {
    if (from !== range) range.value = String(show(si));
    if (from !== number) number.value = String(round(show(si), spec.step / 10));
  };
  sync(value, null);
  range.addEventListener("input", () => {
    const si = q ? fromDisplay(q, Number(range.value)) : Number(range.value);
    sync(si, range);
    clearFieldError(wrap);
    spec.set(caseDoc, si);
    onChange();
  });
  number.addEventListener("input", () => {
    const shown = number.value.trim() === "" ? NaN : Number(number.value);
    if (!Number.isFinite(shown)) {
      setFieldError(wrap, "enter a number");
      return;
    }
    clearFieldError(wrap);
    const si = q ? fromDisplay(q, shown) : shown;
    sync(si, number);
    spec.set(caseDoc, si);
    onChange();
  });
  const wrap = h("div", { class: "field", "data-pointer": spec.pointer },
    h("label", { for: id, text: label }), h("div", { class: "inputs" }, range, number), error);
  return wrap;
}

export function setFieldError(wrap, text) {
  const input = wrap.querySelector("input[type=number], input[type=text]");
  wrap.classList.add("invalid");
  input?.setAttribute("aria-invalid", "true");
  const span = wrap.querySelector(".field-error");
  span.textContent = span.textContent && !span.textContent.includes(text) ? `${span.textContent}; ${text}` : text;
}

export function clearFieldError(wrap) {
  wrap.classList.remove("invalid");
  wrap.querySelectorAll("[aria-invalid]").forEach((n) => n.removeAttribute("aria-invalid"));
  const span = wrap.querySelector(".field-error");
  if (span) span.textContent = "";
}

// --- the steering programme: [[t_s, angle_deg], …], piecewise linear, held after the last point ---

function programme(m) {
  const p = m.after_impact?.steering_wheel_deg;
  return Array.isArray(p) && p.length > 0 ? p : [[0, 0]];
}

function setProgramme(m, points) {
  m.after_impact = m.after_impact ?? {};
  m.after_impact.steering_wheel_deg = points;
}

/** Set the programme's final angle, keeping its shape (as the fit's `steering_wheel_deg` does). */
function setFinalAngle(m, angle) {
  const p = programme(m);
  const final = p[p.length - 1][1];
  if (Math.abs(final) > 1e-9) setProgramme(m, p.map(([t, a]) => [t, (a * angle) / final]));
  else {
    const rise = p[p.length - 1][0] > 0 ? p[p.length - 1][0] : 0.25;
    setProgramme(m, [[0, 0], [rise, angle]]);
  }
}

/** Set the time of the programme's last point, scaling its times (as `steering_rise_s` does). */
function setRise(m, rise) {
  const p = programme(m);
  const last = p[p.length - 1][0];
  if (last > 1e-9) setProgramme(m, p.map(([t, a]) => [(t * rise) / last, a]));
  else setProgramme(m, [[0, 0], [rise, p[p.length - 1][1]]]);
}

const formatPoints = (p) => p.map(([t, a]) => `${Number(t.toFixed(4))}:${Number(a.toFixed(3))}`).join(", ");

function parsePoints(text) {
  const points = [];
  for (const part of text.split(",").map((s) => s.trim()).filter(Boolean)) {
    const [t, a, extra] = part.split(":").map((s) => s.trim());
    if (extra !== undefined || t === undefined || a === undefined || t === "" || a === "") return null;
    const tn = Number(t);
    const an = Number(a);
    if (!Number.isFinite(tn) || !Number.isFinite(an)) return null;
    points.push([tn, an]);
  }
  return points.length > 0 ? points : null;
}

function steeringFields(caseDoc, i, onChange, refresh, limits) {
  const base = `/motion/${i}/after_impact/steering_wheel_deg`;
  const m = () => caseDoc.motion[i];
  const id = fieldId(`${base}/points`);
  const text = h("input", { type: "text", id, value: formatPoints(programme(m())), "aria-describedby": `${id}-error ${id}-hint`, spellcheck: "false" });
  const wrap = h("div", { class: "field", "data-pointer": base },
    h("label", { for: id, text: "Steering programme (t s : steering-wheel °)" }), text,
    h("span", { class: "hint", id: `${id}-hint`, text: "Linear between points, held after the last; positive turns left." }),
    h("span", { class: "field-error", id: `${id}-error`, role: "alert" }));
  text.addEventListener("change", () => {
    const points = parsePoints(text.value);
    if (!points) {
      setFieldError(wrap, "write points as t:angle, separated by commas (e.g. 0:0, 0.25:-360)");
      return;
    }
    clearFieldError(wrap);
    setProgramme(m(), points);
    refresh();
    onChange();
  });
  const update = () => {
    text.value = formatPoints(programme(m()));
  };
  const final = numberField(caseDoc, {
    pointer: `${base}/final`, label: "Steering-wheel angle, final", unitLabel: "°", ...ends(limits.case.angle_deg, 1), step: 1,
    get: (c) => programme(c.motion[i]).at(-1)[1], set: (c, v) => { setFinalAngle(c.motion[i], v); update(); },
  }, onChange);
  const rise = numberField(caseDoc, {
    pointer: `${base}/rise`, label: "Steering rise time", unitLabel: "s", ...ends(limits.case.steering_time_s, 0.01), step: 0.01,
    get: (c) => programme(c.motion[i]).at(-1)[0], set: (c, v) => { setRise(c.motion[i], v); update(); },
  }, onChange);
  return [final, rise, wrap];
}

/**
 * Build the editor for `caseDoc` into `container` (vehicles and collision) and `fitContainer`
 * (the fit's budget). `onChange()` is called after every edit; the case is edited in place.
 * `limits` is the server's `GET /v1/limits` document: the sliders' ranges and the defaults.
 */
export function buildEditor(container, fitContainer, caseDoc, onChange, limits) {
  container.replaceChildren();
  fitContainer.replaceChildren();
  const rebuild = () => buildEditor(container, fitContainer, caseDoc, onChange, limits);
  const L = limits.case;
  const collision = caseDoc.collision;
  if (collision) {
    const fs = h("fieldset", { class: "group" }, h("legend", { text: "Collision" }));
    fs.append(numberField(caseDoc, {
      pointer: "/collision/restitution", label: "Restitution", ...ends(L.restitution, 0.01), step: 0.01,
      get: (c) => c.collision.restitution ?? 0, set: (c, v) => { c.collision.restitution = v; },
    }, onChange));
    if (typeof collision.impulse_ratio === "object" && collision.impulse_ratio !== null) {
      fs.append(numberField(caseDoc, {
        pointer: "/collision/impulse_ratio/fraction_of_critical", label: "Impulse ratio, fraction of critical", ...ends(L.fraction_of_critical, 0.01), step: 0.01,
        get: (c) => c.collision.impulse_ratio.fraction_of_critical ?? 0, set: (c, v) => { c.collision.impulse_ratio.fraction_of_critical = v; },
      }, onChange));
    } else {
      // Kudlich–Slibar's ratio is a friction bound (≥ 0); Brach's is signed.
      const ratio = collision.model === "brach" ? L.impulse_ratio.brach : L.impulse_ratio.kudlich_slibar;
      fs.append(numberField(caseDoc, {
        pointer: "/collision/impulse_ratio", label: "Impulse ratio", ...ends(ratio, 0.01), step: 0.01,
        get: (c) => c.collision.impulse_ratio ?? 0, set: (c, v) => { c.collision.impulse_ratio = v; },
      }, onChange));
    }
    if (typeof collision.normal_deg === "number") {
      fs.append(numberField(caseDoc, {
        pointer: "/collision/normal_deg", label: "Contact normal", unitLabel: "°", ...ends(L.angle_deg, 0.5), step: 0.5,
        get: (c) => c.collision.normal_deg, set: (c, v) => { c.collision.normal_deg = v; },
      }, onChange));
    }
    container.append(fs);
  }
  caseDoc.motion.forEach((m, i) => {
    const vi = caseDoc.vehicles.findIndex((v) => v.id === m.vehicle);
    const swatch = h("span", { class: "swatch", "aria-hidden": "true" });
    swatch.style.background = VEHICLE_COLOURS[Math.max(0, vi) % VEHICLE_COLOURS.length];
    const fs = h("fieldset", { class: "group", "data-vehicle": m.vehicle },
      h("legend", {}, swatch, `${m.vehicle}${caseDoc.collision ? " at impact" : " just after impact"}`));
    const at = `/motion/${i}/at_impact`;
    fs.append(numberField(caseDoc, {
      pointer: `${at}/speed_mps`, label: "Speed", quantity: "speed", ...ends(L.speed_mps, 0.1), step: 0.1,
      get: (c) => c.motion[i].at_impact.speed_mps, set: (c, v) => { c.motion[i].at_impact.speed_mps = v; },
    }, onChange));
    fs.append(numberField(caseDoc, {
      pointer: `${at}/yaw_rate_dps`, label: "Yaw rate", unitLabel: "°/s", ...ends(L.yaw_rate_dps, 1), step: 1,
      get: (c) => c.motion[i].at_impact.yaw_rate_dps ?? L.yaw_rate_dps.default, set: (c, v) => { c.motion[i].at_impact.yaw_rate_dps = v; },
    }, onChange));
    const brakes = h("fieldset", { class: "subgroup" }, h("legend", { text: "Brake factors (1 = locked)" }));
    for (const wheel of WHEELS) {
      brakes.append(numberField(caseDoc, {
        pointer: `/motion/${i}/after_impact/brake_factors/${wheel}`, label: wheel.replace("_", " "), ...ends(L.brake_factor, 0.01), step: 0.01,
        get: (c) => c.motion[i].after_impact?.brake_factors?.[wheel] ?? L.brake_factor.default,
        set: (c, v) => {
          const a = (c.motion[i].after_impact = c.motion[i].after_impact ?? {});
          a.brake_factors = a.brake_factors ?? {};
          a.brake_factors[wheel] = v;
        },
      }, onChange));
    }
    fs.append(brakes);
    const steering = h("fieldset", { class: "subgroup" }, h("legend", { text: "Steering" }));
    steering.append(...steeringFields(caseDoc, i, onChange, rebuild, limits));
    fs.append(steering);
    container.append(fs);
  });
  if (caseDoc.fit) {
    const F = limits.fit;
    fitContainer.append(numberField(caseDoc, {
      pointer: "/fit/max_evaluations", label: "Evaluations at most", ...ends(F.max_evaluations, 10), step: 10,
      get: (c) => c.fit.max_evaluations ?? F.max_evaluations.default, set: (c, v) => { c.fit.max_evaluations = Math.round(v); },
    }, () => {}));
    fitContainer.append(numberField(caseDoc, {
      pointer: "/fit/time_limit_s", label: "Time limit", unitLabel: "s", ...ends(F.time_limit_s, 1), step: 1,
      get: (c) => c.fit.time_limit_s ?? F.time_limit_s.default, set: (c, v) => { c.fit.time_limit_s = v; },
    }, () => {}));
  }
}
