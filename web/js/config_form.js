// A form generated from a resolved default config (GET /api/defaults): one input per leaf,
// sections as collapsible groups, lists of objects (layers) as repeated groups. Every input
// carries data-field = the path the API uses in its errors ("config.container.side_m"), so
// an error from the server lands next to the input it names.
import { h } from "./dom.js";

const OPEN_SECTIONS = new Set(["container", "particles"]);

function leafInput(path, value) {
  const id = "f-" + path.replace(/[^A-Za-z0-9]+/g, "-");
  let input;
  if (typeof value === "boolean") {
    input = h("input", { type: "checkbox", id, "data-field": path, "data-kind": "boolean" });
    input.checked = value;
  } else if (Array.isArray(value)) {
    // A list of numbers or names (sweep.area_ratios, shear.normal_loads_n): comma-separated.
    input = h("input", { type: "text", id, "data-field": path, "data-kind": "list", value: value.join(", ") });
  } else if (typeof value === "number") {
    // Text, not type=number: values such as 4e10 and 2.5e-3 must be typed as they are written.
    input = h("input", { type: "text", inputmode: "decimal", id, "data-field": path, "data-kind": "number",
                         value: String(value) });
  } else {
    input = h("input", { type: "text", id, "data-field": path, "data-kind": "string", value: String(value ?? "") });
  }
  const key = path.slice(path.lastIndexOf(".") + 1);
  return h("div", { class: "field" }, h("label", { for: id }, key), input,
           h("span", { class: "field-error", "data-error-for": path }));
}

function objectFields(path, obj) {
  const scalars = [], groups = [];
  for (const [key, value] of Object.entries(obj)) {
    const sub = path + "." + key;
    if (Array.isArray(value) && value.length > 0 && value.every((v) => v && typeof v === "object")) groups.push(listGroup(sub, key, value));
    else if (value && typeof value === "object" && !Array.isArray(value)) groups.push(sectionGroup(sub, key, value));
    else if (value !== null) scalars.push(leafInput(sub, value));
  }
  return { scalars, groups };
}

function sectionGroup(path, key, obj) {
  const { scalars, groups } = objectFields(path, obj);
  return h("details", { class: "section", open: OPEN_SECTIONS.has(key), "data-section": path },
           h("summary", {}, key, h("span", { class: "field-error", "data-error-for": path })),
           h("div", { class: "fields" }, scalars), groups);
}

function listGroup(path, key, items) {
  const body = h("div", { class: "list-items" });
  const template = JSON.parse(JSON.stringify(items[items.length - 1] || {}));
  const renumber = () => {
    // Rebuild from the values typed so far, so paths stay layers[0..n-1].
    const values = Array.from(body.children).map((el) => readObject(el, el.dataset.path));
    body.replaceChildren(...values.map((v, k) => listItem(path, k, v)));
  };
  items.forEach((item, k) => body.append(listItem(path, k, item)));
  const add = h("button", { type: "button", class: "small", onclick: () => {
    body.append(listItem(path, body.children.length, template));
  } }, "add");
  const remove = h("button", { type: "button", class: "small", onclick: () => {
    if (body.children.length > 1) body.lastElementChild.remove();
    renumber();
  } }, "remove last");
  const group = h("details", { class: "section", "data-section": path, "data-list": path },
                  h("summary", {}, key + " (" + items.length + ")",
                    h("span", { class: "field-error", "data-error-for": path })),
                  body, h("div", { class: "list-buttons" }, add, remove));
  return group;
}

function listItem(path, index, item) {
  const itemPath = path + "[" + index + "]";
  const { scalars, groups } = objectFields(itemPath, item);
  return h("fieldset", { class: "list-item", "data-path": itemPath },
           h("legend", {}, itemPath.slice(itemPath.indexOf(".") + 1),
             h("span", { class: "field-error", "data-error-for": itemPath })),
           h("div", { class: "fields" }, scalars), groups);
}

function readLeaf(input) {
  switch (input.dataset.kind) {
    case "boolean":
      return input.checked;
    case "number": {
      const text = input.value.trim();
      const n = Number(text);
      // An unparsable entry goes to the server as typed: its error then names this field.
      return text !== "" && Number.isFinite(n) ? n : text;
    }
    case "list": {
      const text = input.value.trim();
      if (text === "") return [];
      return text.split(",").map((part) => {
        const t = part.trim();
        const n = Number(t);
        return t !== "" && Number.isFinite(n) ? n : t;
      });
    }
    default:
      return input.value;
  }
}

// Reads the values below `path` back into the shape of the defaults.
function readObject(root, path) {
  const out = {};
  const prefix = path + ".";
  for (const input of root.querySelectorAll("[data-field]")) {
    const field = input.dataset.field;
    if (!field.startsWith(prefix)) continue;
    setPath(out, field.slice(prefix.length), readLeaf(input));
  }
  return out;
}

// "a.b[2].c" -> out.a.b[2].c = value
function setPath(out, rel, value) {
  const keys = [];
  rel.split(".").forEach((part) => {
    const m = part.match(/^([^[]+)((?:\[\d+\])*)$/);
    keys.push(m ? m[1] : part);
    if (m && m[2]) for (const idx of m[2].matchAll(/\[(\d+)\]/g)) keys.push(Number(idx[1]));
  });
  let node = out;
  keys.forEach((key, k) => {
    if (k === keys.length - 1) {
      node[key] = value;
      return;
    }
    if (node[key] === undefined) node[key] = typeof keys[k + 1] === "number" ? [] : {};
    node = node[key];
  });
}

export function buildConfigForm(container, defaults) {
  const { scalars, groups } = objectFields("config", defaults);
  container.replaceChildren(
    h("div", { class: "section-top" }, h("div", { class: "fields" }, scalars)),
    ...groups);
}

export function readConfigForm(container) {
  return readObject(container, "config");
}

export function clearFieldErrors(root) {
  root.querySelectorAll(".field-error").forEach((el) => (el.textContent = ""));
  root.querySelectorAll(".has-error").forEach((el) => el.classList.remove("has-error"));
}

// Shows an API error next to the element whose data-error-for matches its field (or the
// nearest enclosing path: "config.layers[1]" for "config.layers[1].x" if x has no input).
// Returns false when no such element exists, so the caller shows it elsewhere.
export function showFieldError(root, field, message) {
  if (!field) return false;
  let path = field;
  while (path) {
    const slot = root.querySelector('[data-error-for="' + CSS.escape(path) + '"]');
    if (slot) {
      slot.textContent = message;
      const input = root.querySelector('[data-field="' + CSS.escape(path) + '"]');
      if (input) input.classList.add("has-error");
      const section = slot.closest("details");
      if (section) section.open = true;
      return true;
    }
    const cut = Math.max(path.lastIndexOf("."), path.lastIndexOf("["));
    path = cut > 0 ? path.slice(0, cut) : "";
  }
  return false;
}
