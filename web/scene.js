// The scene diagram: an SVG in world coordinates (X east, Y north, metres; headings in degrees
// CCW from +X). Evidence is drawn in black, each simulated vehicle in its own colour. Every drawn
// item carries data-kind (and data-vehicle) so that tests and scripts can find it.

import { fmt, fromDisplay, toDisplay, unit } from "./units.js";

const SVG = "http://www.w3.org/2000/svg";
export const VEHICLE_COLOURS = ["#1762c4", "#c4401a", "#2a8a3e", "#8a2aa0"];
/** Time between the simulated outlines drawn along each path, s. */
const OUTLINE_INTERVAL_S = 0.3;

function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

function titled(node, text) {
  el("title", {}, node).textContent = text;
  return node;
}

/** The outline corners of a vehicle at a pose, world frame, plus a chevron marking its front. */
function outline(vehicle, x, y, headingDeg) {
  const front = vehicle.front_overhang_m + vehicle.cg_to_front_axle_m;
  const rear = front - vehicle.length_m;
  const half = vehicle.width_m / 2;
  const h = (headingDeg * Math.PI) / 180;
  const c = Math.cos(h);
  const s = Math.sin(h);
  const world = ([bx, by]) => [x + c * bx - s * by, y + s * bx + c * by];
  const body = [[front, half], [rear, half], [rear, -half], [front, -half]].map(world);
  const nose = Math.min(0.6, vehicle.length_m * 0.12);
  const chevron = [[front - nose, half * 0.7], [front - 0.08, 0], [front - nose, -half * 0.7]].map(world);
  return { body, chevron };
}

const pts = (list) => list.map(([x, y]) => `${x.toFixed(3)},${y.toFixed(3)}`).join(" ");

/** Draw a vehicle outline at a pose into `parent`. */
function drawVehicle(parent, vehicle, pose, attrs, label) {
  const { body, chevron } = outline(vehicle, pose.position_m[0], pose.position_m[1], pose.heading_deg);
  const g = el("g", attrs, parent);
  el("polygon", { points: pts(body), class: "body" }, g);
  el("polyline", { points: pts(chevron), class: "nose" }, g);
  titled(g, label);
  return g;
}

function niceLength(target) {
  const p = 10 ** Math.floor(Math.log10(target));
  for (const m of [1, 2, 5, 10]) if (m * p >= target) return m * p;
  return 10 * p;
}

export class Scene {
  /** `svg` is the diagram element; `status` an element for short announcements. */
  constructor(svg) {
    this.svg = svg;
    this.view = { cx: 0, cy: 0, scale: 10 };
    this.size = { w: 800, h: 500 };
    this.world = el("g", { class: "world" }, svg);
    this.overlay = el("g", { class: "overlay", "aria-hidden": "true" }, svg);
    this.content = null;
    this.bounds = null;
    // Until the user pans or zooms, the view follows the content (and the window's size).
    this.userMoved = false;
    this.#bindInput();
    new ResizeObserver(() => this.#resize()).observe(svg);
    this.#resize();
  }

  /** Draw a case and (when there is one) its result; `fit` re-centres the view on it. */
  render(caseDoc, result, { fit = false } = {}) {
    this.content = { caseDoc, result };
    this.world.replaceChildren();
    const bounds = new Bounds();
    const vehicles = new Map((caseDoc?.vehicles ?? []).map((v, i) => [v.id, { spec: v, index: i }]));
    const colour = (id) => VEHICLE_COLOURS[(vehicles.get(id)?.index ?? 0) % VEHICLE_COLOURS.length];

    this.#drawRestSpread(vehicles, colour, bounds);
    // Fixed obstacles: segments as thick lines, circles as discs.
    const obstacles = el("g", { class: "obstacles" }, this.world);
    for (const o of caseDoc?.obstacles ?? []) {
      if (o.from_m && o.to_m) {
        bounds.add(o.from_m);
        bounds.add(o.to_m);
        titled(el("line", { x1: o.from_m[0], y1: o.from_m[1], x2: o.to_m[0], y2: o.to_m[1], class: "obstacle-segment", "data-kind": "obstacle", "data-obstacle": o.id }, obstacles),
          `obstacle ${o.id} (wall, e ${o.restitution}, µ ${o.impulse_ratio})`);
      } else if (o.center_m && o.radius_m) {
        bounds.add(o.center_m);
        titled(el("circle", { cx: o.center_m[0], cy: o.center_m[1], r: o.radius_m, class: "obstacle-circle", "data-kind": "obstacle", "data-obstacle": o.id }, obstacles),
          `obstacle ${o.id} (pole, e ${o.restitution}, µ ${o.impulse_ratio})`);
      }
    }
    const sim = el("g", { class: "simulated" }, this.world);
    const evidence = el("g", { class: "evidence" }, this.world);

    for (const m of caseDoc?.motion ?? []) {
      const v = vehicles.get(m.vehicle);
      if (!v) continue;
      bounds.add(m.at_impact.position_m);
      drawVehicle(sim, v.spec, m.at_impact, { "data-kind": "sim-impact", "data-vehicle": m.vehicle, class: "impact", stroke: colour(m.vehicle) },
        `${m.vehicle} at impact`);
    }

    for (const run of result?.vehicles ?? []) {
      const v = vehicles.get(run.vehicle);
      if (!v) continue;
      const stroke = colour(run.vehicle);
      const g = el("g", { "data-vehicle": run.vehicle, stroke }, sim);
      for (const mark of run.tire_marks ?? []) {
        if (mark.points_m.length < 2) continue;
        titled(el("polyline", { points: pts(mark.points_m), class: "sim-mark", "data-kind": "sim-mark", "data-vehicle": run.vehicle, "data-wheel": mark.wheel }, g),
          `${run.vehicle} ${mark.wheel.replace("_", " ")} tyre mark (simulated)`);
        mark.points_m.forEach((p) => bounds.add(p));
      }
      const path = run.trajectory.map((s) => s.position_m);
      path.forEach((p) => bounds.add(p));
      titled(el("polyline", { points: pts(path), class: "sim-path", "data-kind": "sim-path", "data-vehicle": run.vehicle }, g), `${run.vehicle} CG path`);
      let next = OUTLINE_INTERVAL_S;
      for (const s of run.trajectory) {
        if (s.t_s + 1e-9 < next || s.t_s > run.rest.time_s - OUTLINE_INTERVAL_S / 2) continue;
        drawVehicle(g, v.spec, s, { "data-kind": "sim-outline", "data-vehicle": run.vehicle, "data-t": s.t_s, class: "outline" },
          `${run.vehicle} at ${fmt(s.t_s)} s`);
        next = s.t_s + OUTLINE_INTERVAL_S;
      }
      const rest = drawVehicle(g, v.spec, run.rest,
        { "data-kind": "sim-rest", "data-vehicle": run.vehicle, "data-x": run.rest.position_m[0], "data-y": run.rest.position_m[1],
          "data-heading": run.rest.heading_deg, class: "rest" },
        `${run.vehicle} at rest (simulated), ${fmt(run.rest.time_s)} s`);
      rest.querySelector(".body").style.fill = stroke;
    }

    const ev = caseDoc?.evidence;
    for (const mark of ev?.tire_marks ?? []) {
      titled(el("polyline", { points: pts(mark.points_m), class: "ev-mark", "data-kind": "evidence-mark", "data-vehicle": mark.vehicle ?? "" }, evidence),
        `tyre mark (evidence)${mark.vehicle ? `, ${mark.vehicle}` : ""}${mark.wheel ? ` ${mark.wheel.replace("_", " ")}` : ""}`);
      mark.points_m.forEach((p) => bounds.add(p));
    }
    for (const [kind, list] of [["evidence-rest", ev?.rest ?? []], ["evidence-intermediate", ev?.intermediate ?? []]]) {
      list.forEach((pose, i) => {
        bounds.add(pose.position_m);
        const v = vehicles.get(pose.vehicle);
        const label = `${pose.vehicle} ${kind === "evidence-rest" ? "rest" : `intermediate ${i + 1}`} (evidence)`;
        if (v && pose.heading_deg !== undefined && pose.heading_deg !== null) {
          drawVehicle(evidence, v.spec, pose, { "data-kind": kind, "data-vehicle": pose.vehicle, class: kind === "evidence-rest" ? "ev-rest" : "ev-intermediate" }, label);
        } else {
          titled(el("circle", { cx: pose.position_m[0], cy: pose.position_m[1], r: 0.3, class: "ev-point", "data-kind": kind, "data-vehicle": pose.vehicle }, evidence), label);
        }
      });
    }
    const poi = caseDoc?.collision?.point_m;
    if (poi) {
      bounds.add(poi);
      const g = el("g", { "data-kind": "evidence-poi", class: "ev-poi" }, evidence);
      el("circle", { cx: poi[0], cy: poi[1], r: 0.35 }, g);
      el("path", { d: `M${poi[0] - 0.6},${poi[1]} H${poi[0] + 0.6} M${poi[0]},${poi[1] - 0.6} V${poi[1] + 0.6}` }, g);
      titled(g, "collision (impulse) point");
    }
    // Each obstacle impact: a marker at its impulse point.
    for (const impact of result?.impacts ?? []) {
      if (impact.kind !== "obstacle") continue;
      const [x, y] = impact.point_m;
      const g = el("g", { "data-kind": "obstacle-impact", "data-obstacle": impact.obstacle, "data-vehicle": impact.vehicles[0], "data-t": impact.t_s, class: "obstacle-impact" }, sim);
      el("circle", { cx: x, cy: y, r: 0.3 }, g);
      el("path", { d: `M${x - 0.45},${y - 0.45} L${x + 0.45},${y + 0.45} M${x - 0.45},${y + 0.45} L${x + 0.45},${y - 0.45}` }, g);
      titled(g, `${impact.vehicles[0]} hits ${impact.obstacle} at ${fmt(impact.t_s)} s, ΔV ${fmt(impact.delta_v_mps[0])} m/s`);
    }
    // Each secondary vehicle–vehicle impact: a diamond at its impulse point.
    for (const impact of result?.impacts ?? []) {
      if (impact.kind !== "vehicle") continue;
      const [x, y] = impact.point_m;
      const g = el("g", { "data-kind": "vehicle-impact", "data-t": impact.t_s, class: "vehicle-impact" }, sim);
      el("path", { d: `M${x},${y - 0.5} L${x + 0.5},${y} L${x},${y + 0.5} L${x - 0.5},${y} Z` }, g);
      titled(g, `${impact.vehicles.join(" and ")} meet again at ${fmt(impact.t_s)} s, ΔV ${impact.delta_v_mps.map(fmt).join(" / ")} m/s`);
    }
    this.bounds = bounds.empty() ? null : bounds;
    if (fit) this.fitToContent();
    this.#drawOverlay();
  }

  /**
   * Draw these rest poses (an uncertainty report's `rest_draws`: per draw, each vehicle's pose)
   * faintly beneath the simulation from now on; `null` removes them.
   */
  setRestSpread(draws) {
    this.restSpread = draws;
    if (this.content) this.render(this.content.caseDoc, this.content.result);
  }

  #drawRestSpread(vehicles, colour, bounds) {
    if (!this.restSpread?.length) return;
    const g = el("g", { class: "rest-spread", "data-kind": "rest-spread-group" }, this.world);
    for (const draw of this.restSpread) {
      for (const pose of draw.vehicles) {
        const v = vehicles.get(pose.vehicle);
        if (!v || !pose.position_m.every(Number.isFinite)) continue;
        bounds.add(pose.position_m);
        const node = drawVehicle(g, v.spec, pose, { "data-kind": "rest-spread", "data-vehicle": pose.vehicle, "data-row": draw.row, stroke: colour(pose.vehicle) },
          `${pose.vehicle} at rest in posterior draw ${draw.row + 1}`);
        node.querySelector(".body").style.stroke = colour(pose.vehicle);
      }
    }
  }

  /** Centre and zoom so that everything drawn is in view. */
  fitToContent() {
    this.userMoved = false;
    const b = this.bounds;
    if (!b) {
      this.#apply();
      return;
    }
    const margin = 40;
    const spanX = Math.max(b.maxX - b.minX, 5);
    const spanY = Math.max(b.maxY - b.minY, 5);
    this.view.scale = Math.min((this.size.w - 2 * margin) / spanX, (this.size.h - 2 * margin) / spanY);
    this.view.cx = (b.minX + b.maxX) / 2;
    this.view.cy = (b.minY + b.maxY) / 2;
    this.#apply();
  }

  /** Zoom by `factor` about a screen point (default: the centre). */
  zoom(factor, sx = this.size.w / 2, sy = this.size.h / 2) {
    this.userMoved = true;
    const [wx, wy] = this.#toWorld(sx, sy);
    this.view.scale = Math.min(2000, Math.max(0.2, this.view.scale * factor));
    // Keep the world point under (sx, sy) where it was.
    this.view.cx = wx - (sx - this.size.w / 2) / this.view.scale;
    this.view.cy = wy + (sy - this.size.h / 2) / this.view.scale;
    this.#apply();
  }

  pan(dxPx, dyPx) {
    this.userMoved = true;
    this.view.cx -= dxPx / this.view.scale;
    this.view.cy += dyPx / this.view.scale;
    this.#apply();
  }

  /** Redraw what depends on the display units. */
  unitsChanged() {
    this.#drawOverlay();
  }

  #toWorld(sx, sy) {
    const { cx, cy, scale } = this.view;
    return [cx + (sx - this.size.w / 2) / scale, cy - (sy - this.size.h / 2) / scale];
  }

  #apply() {
    const { cx, cy, scale } = this.view;
    this.world.setAttribute("transform", `translate(${this.size.w / 2} ${this.size.h / 2}) scale(${scale} ${-scale}) translate(${-cx} ${-cy})`);
    this.#drawOverlay();
  }

  #resize() {
    const r = this.svg.getBoundingClientRect();
    const w = Math.max(100, Math.round(r.width));
    const h = Math.max(100, Math.round(r.height));
    if (w === this.size.w && h === this.size.h) return;
    this.size = { w, h };
    this.svg.setAttribute("viewBox", `0 0 ${w} ${h}`);
    if (this.userMoved) this.#apply();
    else this.fitToContent();
  }

  #drawOverlay() {
    const o = this.overlay;
    o.replaceChildren();
    // Scale bar: a round length in display units, about 120 px long.
    const q = "length";
    const shown = niceLength(toDisplay(q, 120 / this.view.scale));
    const px = fromDisplay(q, shown) * this.view.scale;
    const x0 = 16;
    const y0 = this.size.h - 18;
    const bar = el("g", { class: "scale-bar", "data-kind": "scale-bar", "data-length": shown, "data-unit": unit(q) }, o);
    el("rect", { x: x0 - 6, y: y0 - 22, width: px + 12 + 50, height: 32, class: "plate" }, bar);
    el("path", { d: `M${x0},${y0 - 6} V${y0} H${x0 + px} V${y0 - 6}` }, bar);
    el("text", { x: x0 + px + 6, y: y0 + 1 }, bar).textContent = `${shown} ${unit(q)}`;
    // North arrow: +Y is north.
    const nx = this.size.w - 28;
    const ny = 16;
    const north = el("g", { class: "north-arrow", "data-kind": "north-arrow" }, o);
    el("rect", { x: nx - 16, y: ny - 6, width: 32, height: 54, class: "plate" }, north);
    el("path", { d: `M${nx},${ny} L${nx + 8},${ny + 26} L${nx},${ny + 20} L${nx - 8},${ny + 26} Z` }, north);
    el("text", { x: nx, y: ny + 44, "text-anchor": "middle" }, north).textContent = "N";
  }

  #bindInput() {
    const svg = this.svg;
    let drag = null;
    svg.addEventListener("pointerdown", (e) => {
      if (e.button !== 0) return;
      drag = { x: e.clientX, y: e.clientY, id: e.pointerId };
      svg.setPointerCapture(e.pointerId);
      svg.classList.add("dragging");
    });
    svg.addEventListener("pointermove", (e) => {
      if (!drag || e.pointerId !== drag.id) return;
      this.pan(e.clientX - drag.x, e.clientY - drag.y);
      drag.x = e.clientX;
      drag.y = e.clientY;
    });
    const end = (e) => {
      if (drag && e.pointerId === drag.id) {
        drag = null;
        svg.classList.remove("dragging");
      }
    };
    svg.addEventListener("pointerup", end);
    svg.addEventListener("pointercancel", end);
    svg.addEventListener("wheel", (e) => {
      e.preventDefault();
      const r = svg.getBoundingClientRect();
      this.zoom(Math.exp(-e.deltaY * 0.0015), e.clientX - r.left, e.clientY - r.top);
    }, { passive: false });
    svg.addEventListener("keydown", (e) => {
      const step = 40;
      const actions = {
        ArrowLeft: () => this.pan(step, 0),
        ArrowRight: () => this.pan(-step, 0),
        ArrowUp: () => this.pan(0, step),
        ArrowDown: () => this.pan(0, -step),
        "+": () => this.zoom(1.25),
        "=": () => this.zoom(1.25),
        "-": () => this.zoom(0.8),
        0: () => this.fitToContent(),
      };
      const act = actions[e.key];
      if (act) {
        e.preventDefault();
        act();
      }
    });
  }
}

class Bounds {
  constructor() {
    this.minX = Infinity;
    this.minY = Infinity;
    this.maxX = -Infinity;
    this.maxY = -Infinity;
  }

  add([x, y]) {
    if (!Number.isFinite(x) || !Number.isFinite(y)) return;
    this.minX = Math.min(this.minX, x);
    this.maxX = Math.max(this.maxX, x);
    this.minY = Math.min(this.minY, y);
    this.maxY = Math.max(this.maxY, y);
  }

  empty() {
    return this.minX > this.maxX;
  }
}
