// The trial and seeker settings as the server declares them (GET /api/settings/schema, from
// backend.control.settings): defaults, bounds, units and descriptions. The console's forms take
// them from here instead of keeping a copy; only the labels and input steps are the console's.

import { getOnce } from "./api.js";

/** The settings schema (fetched once per page; a failed fetch is retried on the next call). */
export function settingsSchema() {
  return getOnce("/api/settings/schema");
}

/** The settings of one group ("esc", "trial", "probe") by name. */
export function byName(schema, group) {
  return Object.fromEntries((schema[group] || []).map((s) => [s.name, s]));
}

/** "(0, 0.5] rad": the accepted range as the server words it, for a field's title. */
export function rangeText(s) {
  if (!s || s.min === undefined) return "";
  const lo = s.min === null ? "−∞" : String(s.min);
  const hi = s.max === null ? "∞" : String(s.max);
  return `${s.min_exclusive || s.min === null ? "(" : "["}${lo}, ${hi}${s.max_exclusive || s.max === null ? ")" : "]"}`;
}

/** Put a setting's bounds on a number input (min/max, with exclusive ends as data attributes
 *  because HTML's min/max are inclusive) and its accepted range in the title. */
export function applyBounds(input, s) {
  if (!input || !s) return;
  if (s.min !== null && s.min !== undefined) input.min = String(s.min);
  if (s.max !== null && s.max !== undefined) input.max = String(s.max);
  input.dataset.minExclusive = String(!!s.min_exclusive);
  input.dataset.maxExclusive = String(!!s.max_exclusive);
  input.dataset.default = String(s.default);
  input.title = `${s.description}: ${rangeText(s)} ${s.unit || ""}`.trim() + ` (default ${s.default})`;
}

/** "a = 0.1 rad, omega = 1 rad/s, …": the defaults of a group in one line. */
export function defaultsLine(settings, labels = {}) {
  return settings.map((s) => `${labels[s.name] || s.name} = ${s.default}${s.unit ? ` ${s.unit}` : ""}`).join(", ");
}
