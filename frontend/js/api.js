// REST client of the MyoSeek server (issue 4 Contract): bearer token, error parsing, 401 handling.
//
// The token lives in sessionStorage (per tab; a window opened from this tab inherits a copy).
// A 401 on any call but the login itself means the token expired or was revoked: the registered
// handler shows the login form over the current page (nothing is torn down), and the call is
// retried once with the new token.

const TOKEN_KEY = "myoseek.token";
const USER_KEY = "myoseek.user";

export class ApiError extends Error {
  /**
   * @param {number} status HTTP status (0 for a network failure)
   * @param {string} message human-readable summary
   * @param {Record<string,string>} fields field path ("esc.a", "weights") -> message
   */
  constructor(status, message, fields = {}) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.fields = fields;
  }
}

export function getToken() {
  return sessionStorage.getItem(TOKEN_KEY);
}

export function setToken(token, username) {
  sessionStorage.setItem(TOKEN_KEY, token);
  if (username) sessionStorage.setItem(USER_KEY, username);
}

export function clearToken() {
  sessionStorage.removeItem(TOKEN_KEY);
}

export function getUsername() {
  return sessionStorage.getItem(USER_KEY) || "";
}

let unauthorizedHandler = null;
let pendingLogin = null;

/** Register `async () => void`, resolved once the user has logged in again. */
export function setUnauthorizedHandler(fn) {
  unauthorizedHandler = fn;
}

/** Ask for a new login once, however many calls failed with 401 at the same time. */
export function reauthenticate() {
  if (!unauthorizedHandler) return Promise.reject(new ApiError(401, "not logged in"));
  if (!pendingLogin) {
    pendingLogin = Promise.resolve(unauthorizedHandler()).finally(() => {
      pendingLogin = null;
    });
  }
  return pendingLogin;
}

const VALUE_ERROR_PREFIX = /^(Value error|Assertion failed),\s*/i;

/**
 * Turn a FastAPI error body into {message, fields}.
 * Accepts {"detail": [{"loc": ["body", "esc", "a"], "msg": "..."}]}, {"detail": "..."},
 * and {"detail": "...", "field": "subject_id"}.
 */
export function parseErrorBody(body, status) {
  const fields = {};
  let message = `request failed (HTTP ${status})`;
  if (body && Array.isArray(body.detail)) {
    const parts = [];
    for (const e of body.detail) {
      const loc = (Array.isArray(e.loc) ? e.loc : []).filter(
        (p) => p !== "body" && p !== "query" && p !== "path",
      );
      const path = loc.join(".");
      const msg = String(e.msg || "invalid value").replace(VALUE_ERROR_PREFIX, "");
      // a whole-body check located at a field (backend/api/errors.py) repeats its path first
      if (!(path in fields)) fields[path] = path && msg.startsWith(`${path}: `) ? msg.slice(path.length + 2) : msg;
      parts.push(path ? `${path}: ${msg}` : msg);
    }
    if (parts.length) message = parts.join("; ");
  } else if (body && typeof body.detail === "string") {
    message = body.detail;
    if (typeof body.field === "string" && body.field) fields[body.field] = body.detail;
  } else if (body && typeof body.error === "string") {
    message = body.error;
    if (typeof body.field === "string" && body.field) fields[body.field] = body.error;
  }
  return { message, fields };
}

function buildUrl(path, query) {
  const url = new URL(path, window.location.origin);
  if (query) {
    for (const [k, v] of Object.entries(query)) {
      if (v !== undefined && v !== null && v !== "") url.searchParams.set(k, String(v));
    }
  }
  return url.toString();
}

/**
 * Call the API. Options: body (JSON), form (URLSearchParams-able object), query, raw (return
 * the Response), auth (default true). Throws ApiError.
 */
export async function api(method, path, opts = {}) {
  const { body, form, query, raw = false, auth = true, retried = false } = opts;
  const headers = { Accept: "application/json" };
  let payload;
  if (form) {
    payload = new URLSearchParams(form);
  } else if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    payload = JSON.stringify(body);
  }
  const token = getToken();
  if (auth && token) headers.Authorization = `Bearer ${token}`;
  let res;
  try {
    res = await fetch(buildUrl(path, query), { method, headers, body: payload });
  } catch (err) {
    throw new ApiError(0, `cannot reach the server (${err.message || err})`);
  }
  if (res.status === 401 && auth && !retried) {
    await reauthenticate();
    return api(method, path, { ...opts, retried: true });
  }
  if (!res.ok) {
    let parsed = null;
    try {
      parsed = await res.json();
    } catch {
      parsed = null;
    }
    const { message, fields } = parseErrorBody(parsed, res.status);
    throw new ApiError(res.status, message, fields);
  }
  if (raw) return res;
  if (res.status === 204) return null;
  const type = res.headers.get("content-type") || "";
  return type.includes("json") ? res.json() : res.text();
}

/** POST /api/auth/token with the OAuth2 password form; stores the token. */
export async function login(username, password) {
  const out = await api("POST", "/api/auth/token", {
    form: { username, password },
    auth: false,
  });
  if (!out || !out.access_token) throw new ApiError(500, "the server sent no token");
  setToken(out.access_token, username);
  return out;
}

const onceCache = new Map();

/** GET ``path`` once per page (a read-only declaration of the server: a schema, a registry);
 *  a failed fetch is forgotten, so the next call retries. */
export function getOnce(path) {
  if (!onceCache.has(path)) {
    onceCache.set(path, api("GET", path).catch((e) => {
      onceCache.delete(path);
      throw e;
    }));
  }
  return onceCache.get(path);
}

/** A list answer may be a bare array or a page {items, total, ...}. */
export function items(answer) {
  if (Array.isArray(answer)) return answer;
  if (answer && Array.isArray(answer.items)) return answer.items;
  return [];
}

/** Download an authenticated resource as a file (the link cannot carry the bearer header). */
export async function download(path, query, filename) {
  const res = await api("GET", path, { query, raw: true });
  const blob = await res.blob();
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

/** URL of the live websocket for a token. */
export function wsUrl(token) {
  const proto = window.location.protocol === "https:" ? "wss:" : "ws:";
  return `${proto}//${window.location.host}/ws/live?token=${encodeURIComponent(token || "")}`;
}
