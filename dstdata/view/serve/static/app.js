// dstdata serve: the store browser page.  Plain DOM, no framework; every value from the
// server is set as text (never as HTML).  Views, by the location hash:
//   #/                    the store: its domains
//   #/d/NAME[/p/PAGE]     a domain: intrinsics and the frame grid (PAGE from 1)
//   #/d/NAME/f/INDEX      a frame: RGB with toggled overlays and LiDAR points
"use strict";

const PAGE = 48;
const state = {
  store: null,               // /api/store
  frame: null,               // /api/frame of the frame view
  on: new Set(["points"]),   // overlays switched on (kept from frame to frame)
  opacity: 0.6,
  zoom: "fit",
  points: null,              // the last points list drawn {n, near, far, z, u, v, rgb}
};
window.dstView = state;       // for people poking at the console (and the browser test)

// ------------------------------------------------------------------------------ helpers
function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (k.startsWith("data-")) e.setAttribute(k, v);
    else if (k in e) e[k] = v;
    else e.setAttribute(k, v);
  }
  for (const c of children) if (c !== null && c !== undefined) e.append(c);
  return e;
}

function q(params) {
  return new URLSearchParams(params).toString();
}

async function getJSON(url) {
  const r = await fetch(url);
  const body = await r.json().catch(() => ({ error: `${r.status} ${r.statusText}` }));
  if (!r.ok) throw new Error(body.error || `${r.status}`);
  return body;
}

function fmt(v) {
  if (typeof v === "number") {
    if (Number.isInteger(v)) return String(v);
    return Math.abs(v) >= 1e4 || Math.abs(v) < 1e-3 ? v.toExponential(3) : v.toPrecision(5);
  }
  if (v === null || v === undefined || v === "") return "—";
  if (Array.isArray(v) && v.length === 16 && v.every((x) => typeof x === "number")) {
    return [0, 4, 8, 12].map((i) => `[${v.slice(i, i + 4).map(fmt).join(" ")}]`).join(" ");
  }
  if (Array.isArray(v)) return v.map(fmt).join(", ");
  return String(v);
}

function status(text) {
  document.getElementById("status").textContent = text || "";
}

function setMain(...nodes) {
  const main = document.getElementById("main");
  main.replaceChildren(...nodes);
}

function ready(flag) {
  document.body.dataset.state = flag ? "ready" : "loading";
}

function domainInfo(name) {
  return state.store.domains.find((d) => d.name === name);
}

// ------------------------------------------------------------------------------ sidebar
function renderSidebar(current) {
  const list = document.getElementById("domain-list");
  list.replaceChildren(...state.store.domains.map((d) => el(
    "li", { class: d.name === current ? "current" : "", "data-domain": d.name },
    el("a", { href: `#/d/${encodeURIComponent(d.name)}` },
      d.name,
      el("span", { class: "sub", text: `${d.kind} · ${d.frames} frames · ` +
        `${d.canvas.width}×${d.canvas.height}` })),
  )));
}

// ------------------------------------------------------------------------------ store
function renderStore() {
  renderSidebar(null);
  const rows = state.store.domains.map((d) => el("tr", { "data-domain": d.name },
    el("td", {}, el("a", { href: `#/d/${encodeURIComponent(d.name)}`, text: d.name })),
    el("td", { text: d.kind }), el("td", { text: d.frames }),
    el("td", { text: `${d.canvas.width}×${d.canvas.height}` }),
    el("td", { text: fmt(d.intrinsics.fx.median) }),
    el("td", { text: `${fmt(d.intrinsics.fov_x_deg.median)}° × ${fmt(d.intrinsics.fov_y_deg.median)}°` }),
    el("td", { text: d.layers.map((l) => l.name).join(", ") || "—" })));
  setMain(
    el("h1", { text: "Store" }),
    el("div", { class: "card" },
      el("div", { class: "facts" },
        el("span", {}, el("b", { text: "format " }), `${state.store.format_version}`),
        el("span", {}, el("b", { text: "created by " }), `${state.store.created_by}`),
        el("span", {}, el("b", { text: "domains " }), `${state.store.domains.length}`)),
      state.store.domains.length
        ? el("table", { id: "domains-table", class: "num" },
          el("tr", {}, ...["domain", "kind", "frames", "canvas", "fx (median)", "FOV",
            "layers"].map((h) => el("th", { text: h }))),
          ...rows)
        : el("p", { class: "hint", text: "This store has no committed domain yet." })),
  );
  ready(true);
}

// ------------------------------------------------------------------------------ domain
function intrinsicsTable(k) {
  const row = (name, unit) => {
    const s = k[name];
    const range = s.min === s.max ? "" : `${fmt(s.min)} … ${fmt(s.max)}`;
    return el("tr", {}, el("th", { text: name }), el("td", { text: fmt(s.median) }),
      el("td", { text: range }), el("td", { class: "hint", text: unit }));
  };
  return el("table", { class: "num", id: "intrinsics" },
    el("tr", {}, el("th", { text: "" }), el("th", { text: "median" }),
      el("th", { text: "range over frames" }), el("th", { text: "" })),
    row("fx", "px"), row("fy", "px"), row("cx", "px"), row("cy", "px"),
    row("width", "px"), row("height", "px"), row("fov_x_deg", "deg"), row("fov_y_deg", "deg"));
}

function counts(obj) {
  return Object.entries(obj).map(([k, v]) => `${k || "(none)"} ${v}`).join(", ");
}

async function renderDomain(name, page) {
  const d = domainInfo(name);
  renderSidebar(name);
  if (!d) {
    setMain(el("p", { class: "error", text: `No domain ${name} in this store.` }));
    ready(true);
    return;
  }
  const pages = Math.max(1, Math.ceil(d.frames / PAGE));
  page = Math.min(Math.max(1, page), pages);
  const attrs = d.attrs || {};
  const card = el("div", { class: "card" },
    el("div", { class: "facts" },
      el("span", {}, el("b", { text: "kind " }), d.kind),
      el("span", {}, el("b", { text: "frames " }), `${d.frames}`),
      el("span", {}, el("b", { text: "sequences " }), `${d.sequences}`),
      el("span", {}, el("b", { text: "canvas " }), `${d.canvas.width}×${d.canvas.height} px`),
      attrs.dataset ? el("span", {}, el("b", { text: "dataset " }), `${attrs.dataset}`) : null,
      attrs.camera ? el("span", {}, el("b", { text: "camera " }), `${attrs.camera}`) : null,
      attrs.source_domain ? el("span", {}, el("b", { text: "source " }),
        `${attrs.source_domain} (${attrs.method || ""})`) : null,
      el("span", {}, el("b", { text: "splits " }), counts(d.splits)),
      el("span", {}, el("b", { text: "depth " }), counts(d.depth_kinds))),
    el("div", { class: "facts" },
      el("span", {}, el("b", { text: "arrays " }), d.arrays.join(", ")),
      el("span", {}, el("b", { text: "layers " }),
        d.layers.map((l) => `${l.name} (${l.dtype})`).join(", ") || "none")),
    el("h2", { text: `Intrinsics (${d.intrinsics.distinct} distinct K)` }),
    intrinsicsTable(d.intrinsics),
    el("details", {}, el("summary", { text: "all domain attributes" }),
      el("pre", { text: JSON.stringify(attrs, null, 2) })));
  const grid = el("div", { id: "grid" });
  const pager = (id) => el("div", { class: "pager", id },
    el("button", { text: "‹ previous", disabled: page <= 1,
      onclick: () => { location.hash = `#/d/${encodeURIComponent(name)}/p/${page - 1}`; } }),
    el("span", { class: "page-of", text: `page ${page} of ${pages}` }),
    el("button", { text: "next ›", disabled: page >= pages,
      onclick: () => { location.hash = `#/d/${encodeURIComponent(name)}/p/${page + 1}`; } }));
  setMain(el("h1", { text: name }), card,
    el("h2", { text: `Frames ${(page - 1) * PAGE} … ${Math.min(page * PAGE, d.frames) - 1}` }),
    pager("pager-top"), grid, pager("pager-bottom"));
  const data = await getJSON(`/api/frames?${q({ domain: name, offset: (page - 1) * PAGE, limit: PAGE })}`);
  const ar = `${d.intrinsics.width.median} / ${d.intrinsics.height.median}`;
  const loads = [];
  grid.replaceChildren(...data.frames.map((f) => {
    const img = el("img", { alt: `frame ${f.index}`, loading: "lazy",
      src: `/thumb.png?${q({ domain: name, index: f.index })}` });
    img.style.setProperty("--ar", ar);
    loads.push(new Promise((res) => { img.onload = res; img.onerror = () => { explain(img.src); res(); }; }));
    return el("a", { class: "cell", "data-index": f.index,
      href: `#/d/${encodeURIComponent(name)}/f/${f.index}`,
      title: `${f.sequence}/${f.frame_key} (${f.camera}, ${f.split || "no split"}, depth ${f.depth_kind})` },
    img, el("div", { class: "cap" }, el("b", { text: `#${f.index}` }),
      ` ${f.sequence}/${f.frame_key}`));
  }));
  await Promise.all(loads);
  ready(true);
}

// ------------------------------------------------------------------------------ frame
function planeURL(f, name) {
  return `/plane.png?${q({ domain: f.domain, index: f.index, name })}`;
}

function legend(plane) {
  if (!plane.legend) return null;
  const stops = state.store.turbo;
  const bar = el("div", { class: "bar" });
  bar.style.background = `linear-gradient(to right, ${stops.join(", ")})`;
  return el("div", { class: "legend", "data-legend": plane.name },
    bar, el("div", { class: "ends" },
      el("span", { text: `far ${fmt(plane.legend.far)} m` }),
      el("span", { text: `near ${fmt(plane.legend.near)} m` })));
}

function loaded(img) {
  return img.complete && img.naturalWidth > 0
    ? Promise.resolve()
    : new Promise((res) => { img.addEventListener("load", res, { once: true });
      img.addEventListener("error", () => { explain(img.src); res(); }, { once: true }); });
}

async function explain(url) {              // a picture the server refused: say why
  const r = await fetch(url);
  const body = await r.json().catch(() => ({ error: `${r.status} ${r.statusText}` }));
  status(body.error || `${r.status}`);
}

async function syncOverlays() {
  const f = state.frame;
  const viewer = document.getElementById("viewer");
  if (!f || !viewer) return;
  viewer.dataset.ready = "0";
  const waits = [loaded(document.getElementById("rgb"))];
  for (const p of f.planes) {
    let img = viewer.querySelector(`img.overlay[data-plane="${CSS.escape(p.name)}"]`);
    const on = state.on.has(p.name);
    if (on && !img) {
      img = el("img", { class: "overlay", alt: p.name, "data-plane": p.name, src: planeURL(f, p.name) });
      viewer.append(img);
    }
    if (img) {
      img.hidden = !on;
      img.style.opacity = String(state.opacity);
      if (on) waits.push(loaded(img));
    }
  }
  const canvas = document.getElementById("points");
  if (canvas) {
    canvas.hidden = !state.on.has("points");
    canvas.style.opacity = "1";
    if (!canvas.hidden) waits.push(drawPoints(f, canvas));
  }
  const legends = document.getElementById("legends");
  legends.replaceChildren(...f.planes.filter((p) => state.on.has(p.name) ||
    (p.name === "depth" && state.on.has("points") && f.points)).map(legend).filter(Boolean));
  await Promise.all(waits);
  viewer.dataset.ready = "1";
  ready(true);
}

async function drawPoints(f, canvas) {
  if (!state.points || state.points.key !== `${f.domain}/${f.index}`) {
    const r = await fetch(`/points.bin?${q({ domain: f.domain, index: f.index })}`);
    if (!r.ok) throw new Error(`points: ${r.status}`);
    const buf = await r.arrayBuffer();
    const head = new DataView(buf, 0, 12);
    const n = head.getUint32(0, true);
    state.points = {
      key: `${f.domain}/${f.index}`, n,
      near: head.getFloat32(4, true), far: head.getFloat32(8, true),
      z: new Float32Array(buf, 12, n),
      u: new Uint16Array(buf, 12 + 4 * n, n),
      v: new Uint16Array(buf, 12 + 6 * n, n),
      rgb: new Uint8Array(buf, 12 + 8 * n, 3 * n),
    };
  }
  const pts = state.points;
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const shown = canvas.getBoundingClientRect().width || canvas.width;
  const s = Math.max(1, Math.ceil(2 * canvas.width / shown));  // about 2 screen pixels
  const h = Math.floor(s / 2);
  for (let i = 0; i < pts.n; i++) {       // far to near: the nearest return ends on top
    ctx.fillStyle = `rgb(${pts.rgb[3 * i]},${pts.rgb[3 * i + 1]},${pts.rgb[3 * i + 2]})`;
    ctx.fillRect(pts.u[i] - h, pts.v[i] - h, s, s);
  }
  canvas.dataset.points = String(pts.n);
}

async function inspect(ev) {
  const f = state.frame;
  const rgb = document.getElementById("rgb");
  const box = rgb.getBoundingClientRect();
  const x = Math.floor((ev.clientX - box.left) * rgb.naturalWidth / box.width);
  const y = Math.floor((ev.clientY - box.top) * rgb.naturalHeight / box.height);
  if (x < 0 || y < 0 || x >= rgb.naturalWidth || y >= rgb.naturalHeight) return;
  const data = await getJSON(`/api/pixel?${q({ domain: f.domain, index: f.index, x, y })}`);
  const table = document.getElementById("pixel");
  table.replaceChildren(el("tr", {}, el("th", { text: "pixel" }), el("td", { text: `x ${x}, y ${y}` })),
    ...Object.entries(data.values).map(([k, v]) => el("tr", {}, el("th", { text: k }),
      el("td", { text: fmt(v) }))));
}

function toggles(f) {
  const box = el("div", { id: "toggles" });
  const add = (name, kind, hint) => box.append(el("label", {},
    el("input", { type: "checkbox", class: "layer-toggle", "data-plane": name,
      checked: state.on.has(name),
      onchange: (e) => { if (e.target.checked) state.on.add(name); else state.on.delete(name);
        syncOverlays(); } }),
    name, el("span", { class: "kind", text: hint || kind })));
  if (f.points) add("points", "lidar", "LiDAR points");
  for (const p of f.planes) add(p.name, p.kind, p.layer ? `layer · ${p.kind}` : p.kind);
  return box;
}

function metaTable(row) {
  const skip = new Set(["index"]);
  return el("table", { id: "meta", class: "num" }, ...Object.entries(row)
    .filter(([k]) => !skip.has(k))
    .map(([k, v]) => el("tr", {}, el("th", { text: k }), el("td", { text: fmt(v) }))));
}

async function renderFrame(name, index) {
  renderSidebar(name);
  const d = domainInfo(name);
  if (!d) {
    setMain(el("p", { class: "error", text: `No domain ${name} in this store.` }));
    ready(true);
    return;
  }
  const f = await getJSON(`/api/frame?${q({ domain: name, index })}`);
  state.frame = f;
  const go = (i) => { location.hash = `#/d/${encodeURIComponent(name)}/f/${i}`; };
  const page = Math.floor(index / PAGE) + 1;
  const rgb = el("img", { id: "rgb", alt: `${f.name} RGB`, src: planeURL(f, "image"),
    onclick: inspect });
  const canvas = f.points ? el("canvas", { id: "points", class: "overlay",
    width: f.canvas.width, height: f.canvas.height }) : null;
  const viewer = el("div", { id: "viewer", "data-ready": "0" }, rgb, canvas);
  const zoom = el("select", { id: "zoom", onchange: (e) => { state.zoom = e.target.value; applyZoom(f); } },
    ...["fit", "1", "2", "4"].map((z) => el("option", { value: z, text: z === "fit" ? "fit" : `${z}×`,
      selected: state.zoom === z })));
  const opacity = el("input", { type: "range", id: "opacity", min: 0, max: 1, step: 0.05,
    value: state.opacity, oninput: (e) => { state.opacity = Number(e.target.value); syncOverlays(); } });
  setMain(
    el("div", { class: "toolbar" },
      el("a", { href: `#/d/${encodeURIComponent(name)}/p/${page}`, text: `‹ ${name} grid` }),
      el("button", { id: "prev", text: "◀", title: "previous frame (←)", disabled: index <= 0,
        onclick: () => go(index - 1) }),
      el("input", { type: "number", id: "index", min: 0, max: f.frames - 1, value: index,
        onchange: (e) => go(Math.min(Math.max(0, Number(e.target.value) | 0), f.frames - 1)) }),
      el("span", { text: `of ${f.frames}` }),
      el("button", { id: "next", text: "▶", title: "next frame (→)", disabled: index >= f.frames - 1,
        onclick: () => go(index + 1) }),
      el("span", { class: "frame-name", text: f.name })),
    el("div", { id: "frame-layout" },
      el("div", { id: "viewer-wrap" }, viewer),
      el("div", { id: "controls" },
        el("h2", { text: "Overlays" }), toggles(f),
        el("label", {}, "opacity", opacity),
        el("label", {}, "zoom", zoom),
        el("div", { id: "legends" }),
        el("h2", { text: "Pixel" }),
        el("table", { id: "pixel" }, el("tr", {}, el("td", { class: "hint",
          text: "click the image to read every plane at a pixel" }))))),
    el("h2", { text: "Frame" }), metaTable(f.row));
  applyZoom(f);
  await syncOverlays();
}

function applyZoom(f) {
  const viewer = document.getElementById("viewer");
  if (!viewer) return;
  viewer.classList.toggle("zoomed", state.zoom !== "fit");
  viewer.style.setProperty("--zw", `${f.canvas.width * Number(state.zoom || 1)}px`);
  if (state.on.has("points")) syncOverlays();
}

// ------------------------------------------------------------------------------ routing
async function route() {
  ready(false);
  status("");
  const parts = location.hash.replace(/^#\/?/, "").split("/").map(decodeURIComponent);
  try {
    if (!state.store) {
      state.store = await getJSON("/api/store");
      document.getElementById("store-url").textContent = state.store.url;
    }
    if (parts[0] === "d" && parts[1]) {
      if (parts[2] === "f") await renderFrame(parts[1], Number(parts[3]) | 0);
      else await renderDomain(parts[1], parts[2] === "p" ? Number(parts[3]) | 0 : 1);
    } else {
      renderStore();
    }
  } catch (err) {
    status(String(err.message || err));
    setMain(el("p", { class: "error", text: String(err.message || err) }));
    ready(true);
  }
}

document.addEventListener("keydown", (e) => {
  if (!state.frame || !location.hash.includes("/f/") || e.target.tagName === "INPUT") return;
  const f = state.frame;
  if (e.key === "ArrowLeft" && f.index > 0) location.hash = `#/d/${encodeURIComponent(f.domain)}/f/${f.index - 1}`;
  if (e.key === "ArrowRight" && f.index < f.frames - 1) location.hash = `#/d/${encodeURIComponent(f.domain)}/f/${f.index + 1}`;
  if (e.key === "Escape") location.hash = `#/d/${encodeURIComponent(f.domain)}/p/${Math.floor(f.index / PAGE) + 1}`;
});
window.addEventListener("hashchange", route);
window.addEventListener("resize", () => { if (state.frame && state.on.has("points")) syncOverlays(); });
route();
