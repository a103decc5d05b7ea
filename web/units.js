// Display units. Cases and results stay SI (m, m/s, degrees); only what the page shows and reads
// from its fields is converted.

const FT_PER_M = 1 / 0.3048;
const MPH_PER_MPS = 1 / 0.44704;
const KMH_PER_MPS = 3.6;

export const SYSTEMS = {
  si: { length: { unit: "m", perSi: 1 }, speed: { unit: "km/h", perSi: KMH_PER_MPS } },
  us: { length: { unit: "ft", perSi: FT_PER_M }, speed: { unit: "mph", perSi: MPH_PER_MPS } },
};

let current = "si";

/** Switch the display system ("si" or "us"). */
export function setSystem(name) {
  if (!(name in SYSTEMS)) throw new Error(`unknown unit system ${name}`);
  current = name;
}

export function system() {
  return current;
}

/** The unit label of a quantity ("length", "speed") in the current system. */
export function unit(quantity) {
  return SYSTEMS[current][quantity].unit;
}

/** An SI value in display units. */
export function toDisplay(quantity, si) {
  return si * SYSTEMS[current][quantity].perSi;
}

/** A display value back in SI. */
export function fromDisplay(quantity, shown) {
  return shown / SYSTEMS[current][quantity].perSi;
}

/** A number rounded for reading, without trailing noise. */
export function fmt(value, digits = 2) {
  if (value === null || value === undefined || !Number.isFinite(value)) return "–";
  return value.toFixed(digits);
}

/** The display quantity of a fit parameter, or null when it has no unit to convert. */
export function quantityOfParam(param) {
  if (param === "speed_mps") return "speed";
  if (param === "collision_point_offset_m") return "length";
  return null;
}

/** The unit label of a fit parameter in the current system. */
export function paramUnit(param) {
  const q = quantityOfParam(param);
  if (q) return unit(q);
  if (param.endsWith("_deg")) return "°";
  if (param.endsWith("_dps")) return "°/s";
  if (param.endsWith("_s")) return "s";
  return "";
}

/** A fit parameter's SI value in display units. */
export function paramToDisplay(param, si) {
  const q = quantityOfParam(param);
  return q ? toDisplay(q, si) : si;
}
