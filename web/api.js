// The service's /v1 calls, always same-origin, with the bearer token when one is set.

let token = "";

export function setToken(value) {
  token = value.trim();
}

function headers(extra = {}) {
  const h = { Accept: "application/json", ...extra };
  if (token) h.Authorization = `Bearer ${token}`;
  return h;
}

/** Thrown for every non-2xx answer; `problem` is the problem+json document when there is one. */
export class ApiError extends Error {
  constructor(status, problem) {
    super(problem?.detail || problem?.title || `HTTP ${status}`);
    this.status = status;
    this.problem = problem;
  }
}

async function request(method, path, body, signal) {
  const init = { method, headers: headers(body === undefined ? {} : { "Content-Type": "application/json" }), signal };
  if (body !== undefined) init.body = typeof body === "string" ? body : JSON.stringify(body);
  let res;
  try {
    res = await fetch(path, init);
  } catch (e) {
    if (e.name === "AbortError") throw e;
    throw new ApiError(0, { title: "Network error", detail: `the server could not be reached (${e.message})` });
  }
  const text = await res.text();
  let json = null;
  try {
    json = text ? JSON.parse(text) : null;
  } catch {
    json = null;
  }
  if (!res.ok) {
    throw new ApiError(res.status, json && typeof json === "object" ? json : { title: `HTTP ${res.status}`, detail: text.slice(0, 300) });
  }
  return { status: res.status, body: json };
}

export const listFixtures = () => request("GET", "/v1/fixtures").then((r) => r.body.items);
export const getFixture = (name) => request("GET", `/v1/fixtures/${encodeURIComponent(name)}`).then((r) => r.body);
export const simulate = (caseDoc, signal) => request("POST", "/v1/simulate", caseDoc, signal).then((r) => r.body);
export const createFit = (caseDoc) => request("POST", "/v1/fits", caseDoc).then((r) => r.body);
export const getFit = (id, signal) => request("GET", `/v1/fits/${encodeURIComponent(id)}`, undefined, signal).then((r) => r.body);
/** The valid ranges and defaults of the values the editor offers (`GET /v1/limits`). */
export const getLimits = () => request("GET", "/v1/limits").then((r) => r.body);
export const cancelFit = (id) => request("DELETE", `/v1/fits/${encodeURIComponent(id)}`).then((r) => r.body);
export const createUncertainty = (caseDoc) => request("POST", "/v1/uncertainties", caseDoc).then((r) => r.body);
export const getUncertainty = (id, signal) => request("GET", `/v1/uncertainties/${encodeURIComponent(id)}`, undefined, signal).then((r) => r.body);
export const cancelUncertainty = (id) => request("DELETE", `/v1/uncertainties/${encodeURIComponent(id)}`).then((r) => r.body);

/** A text resource (a CSV table, an SVG plot) under /v1, with the token. */
export async function fetchText(path) {
  const res = await fetch(path, { headers: headers({ Accept: "*/*" }) });
  if (!res.ok) throw new ApiError(res.status, await res.json().catch(() => null));
  return { text: await res.text(), type: res.headers.get("content-type") ?? "text/plain" };
}

/** Follow an uncertainty run's events, as `followFit` follows a fit's. */
export const followUncertainty = (id, onEvent, signal) => followJob("uncertainties", getUncertainty, id, onEvent, signal);

/**
 * Follow a fit's events. EventSource cannot send an Authorization header, so the stream is read
 * with fetch (which can); when streaming is unavailable or breaks off, the fit is polled instead.
 * `onEvent(name, data)` gets `snapshot`, `progress` and `done`; resolves after `done`.
 */
export function followFit(id, onEvent, signal) {
  return followJob("fits", getFit, id, onEvent, signal);
}

/** Follow the events of job `id` under `/v1/{collection}`, polling with `getJob` when streaming fails. */
async function followJob(collection, getJob, id, onEvent, signal) {
  try {
    const res = await fetch(`/v1/${collection}/${encodeURIComponent(id)}/events`, {
      headers: headers({ Accept: "text/event-stream" }),
      signal,
    });
    if (!res.ok) throw new ApiError(res.status, await res.json().catch(() => null));
    if (!res.body) throw new Error("no streaming body");
    const reader = res.body.pipeThrough(new TextDecoderStream()).getReader();
    let buffer = "";
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      buffer += value.replace(/\r\n/g, "\n");
      let end;
      while ((end = buffer.indexOf("\n\n")) >= 0) {
        const block = buffer.slice(0, end);
        buffer = buffer.slice(end + 2);
        const event = parseEvent(block);
        if (!event) continue;
        onEvent(event.name, event.data);
        if (event.name === "done") return;
      }
    }
  } catch (e) {
    if (e.name === "AbortError") throw e;
    if (e instanceof ApiError && e.status !== 0) throw e;
  }
  // The stream ended without `done` (or could not be read): poll until the fit has finished.
  for (;;) {
    const job = await getJob(id, signal);
    const terminal = !["queued", "running"].includes(job.status);
    onEvent(terminal ? "done" : "progress", { id: job.id, status: job.status, progress: job.progress, detail: job.detail });
    if (terminal) return;
    await sleep(500, signal);
  }
}

/** Wait `ms`, or reject with an AbortError once `signal` aborts; leaves no listener behind. */
function sleep(ms, signal) {
  return new Promise((resolve, reject) => {
    const aborted = () => new DOMException("aborted", "AbortError");
    if (signal?.aborted) {
      reject(aborted());
      return;
    }
    const onAbort = () => {
      clearTimeout(timer);
      reject(aborted());
    };
    const timer = setTimeout(() => {
      signal?.removeEventListener("abort", onAbort);
      resolve();
    }, ms);
    signal?.addEventListener("abort", onAbort, { once: true });
  });
}

function parseEvent(block) {
  let name = "message";
  const data = [];
  for (const line of block.split("\n")) {
    if (line.startsWith(":")) continue;
    const colon = line.indexOf(":");
    const field = colon < 0 ? line : line.slice(0, colon);
    const value = colon < 0 ? "" : line.slice(colon + 1).replace(/^ /, "");
    if (field === "event") name = value;
    else if (field === "data") data.push(value);
  }
  if (data.length === 0) return null;
  try {
    return { name, data: JSON.parse(data.join("\n")) };
  } catch {
    return null;
  }
}
