// The dashboard's only way to the server: the public REST API (see /api/openapi.json).
// Every failure becomes an ApiError carrying the server's {code, message, field}, so views
// can put a message next to the input it names.

const TOKEN_KEY = "conedem.apiToken";

export class ApiError extends Error {
  constructor(status, code, message, field) {
    super(message);
    this.status = status;
    this.code = code;
    this.field = field || null;
  }
}

export function getToken() {
  return localStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(token) {
  if (token) localStorage.setItem(TOKEN_KEY, token);
  else localStorage.removeItem(TOKEN_KEY);
}

async function request(method, path, body, contentType) {
  const headers = {};
  // The token is only needed by mutating endpoints; reads never send it.
  if (method !== "GET" && getToken()) headers["Authorization"] = "Bearer " + getToken();
  if (contentType) headers["Content-Type"] = contentType;
  let response;
  try {
    response = await fetch(path, { method, headers, body });
  } catch (e) {
    throw new ApiError(0, "network", "the server cannot be reached (" + e.message + ")", null);
  }
  const text = await response.text();
  let data = null;
  if (text && (response.headers.get("Content-Type") || "").includes("json")) {
    try {
      data = JSON.parse(text);
    } catch (e) {
      data = null;
    }
  }
  if (!response.ok) {
    const err = (data && data.error) || {};
    throw new ApiError(response.status, err.code || "http_" + response.status,
                       err.message || response.statusText || "request failed", err.field);
  }
  return data !== null ? data : text;
}

export const api = {
  get: (path) => request("GET", path),
  postJson: (path, value) => request("POST", path, JSON.stringify(value), "application/json"),
  postForm: (path, formData) => request("POST", path, formData),  // the browser sets the boundary
  del: (path) => request("DELETE", path),
};
