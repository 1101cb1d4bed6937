"use strict";
// hdhair serve: the page. Talks to the API of pipeline/serve/app.py only (same origin, no
// network beyond it). window.hdhairServe holds the state tests read.
(function () {
  const $ = (id) => document.getElementById(id);
  const state = { runId: null, status: null, last: null, photo: null, example: false, info: null };
  window.hdhairServe = state;
  const STAGES = [["preprocess", "photo: face, mask, orientation"], ["irhairnet", "3-D fields (IRHairNet)"],
                  ["fit", "fit to the photo"], ["grow", "strands"], ["fit_cover", "cover the visible hair"], ["curl", "curls"],
                  ["groom", "groom"], ["metrics", "report"], ["write", "files"]];
  const OPTIONAL = ["fit", "fit_cover"];  // stages a run may skip (fit off; fit_cover with volume rooting)
  const key = (name) => (name && name.startsWith("grow_") ? "grow" : name);

  async function api(url, opts) {
    const r = await fetch(url, opts);
    let body = null;
    try { body = await r.json(); } catch (e) { body = null; }
    if (!r.ok) {
      let msg = (body && body.error) || `${r.status} ${r.statusText}`;
      const ra = r.headers.get("Retry-After");
      if (r.status === 503 && ra) msg += ` (retry in about ${ra} s)`;
      const err = new Error(msg); err.status = r.status; throw err;
    }
    return body;
  }

  // ------------------------------------------------------------ start form
  function setPhoto(file) {
    state.photo = file; state.example = false;
    $("drop").classList.toggle("chosen", !!file);
    $("drop-name").textContent = file ? `${file.name} (${(file.size / 1e6).toFixed(2)} MB)` : "";
    $("go").disabled = !file;
  }
  const drop = $("drop");
  drop.addEventListener("click", () => $("photo").click());
  drop.addEventListener("keydown", (e) => { if (e.key === "Enter" || e.key === " ") $("photo").click(); });
  $("photo").addEventListener("change", (e) => setPhoto(e.target.files[0] || null));
  for (const ev of ["dragenter", "dragover"]) drop.addEventListener(ev, (e) => { e.preventDefault(); drop.classList.add("over"); });
  for (const ev of ["dragleave", "drop"]) drop.addEventListener(ev, (e) => { e.preventDefault(); drop.classList.remove("over"); });
  drop.addEventListener("drop", (e) => { if (e.dataTransfer.files.length) setPhoto(e.dataTransfer.files[0]); });
  $("example").addEventListener("click", () => { state.example = true; submit(); });
  $("go").addEventListener("click", () => submit());

  function optionsForm(opts) {
    const fd = new FormData();
    fd.append("grower", opts ? opts.grower : $("grower").value);
    fd.append("strands", opts ? opts.n_strands : $("strands").value);
    fd.append("formats", opts ? opts.formats.join(",")
      : [...document.querySelectorAll("#formats input:checked")].map((x) => x.value).join(","));
    fd.append("previews", (opts ? opts.previews : $("previews").checked) ? "1" : "0");
    fd.append("fit", (opts ? opts.fit !== false : $("fit").checked) ? "1" : "0");
    if (opts) fd.append("seed", opts.seed);
    return fd;
  }

  async function post(fd, errBox) {
    errBox.textContent = "";
    try {
      const r = await api("/api/runs", { method: "POST", body: fd });
      history.pushState({}, "", r.url);
      showRun(r.id);
    } catch (e) { errBox.textContent = e.message; }
  }

  function submit() {
    const fd = optionsForm(null);
    if (state.example) fd.append("example", "1");
    else if (state.photo) fd.append("photo", state.photo, state.photo.name);
    else { $("start-error").textContent = "choose a photo first"; return; }
    post(fd, $("start-error"));
  }

  $("mask-file").addEventListener("change", (e) => { $("rerun").disabled = !e.target.files.length; });
  $("rerun").addEventListener("click", () => {
    const f = $("mask-file").files[0];
    if (!f || !state.last) return;
    const fd = optionsForm(state.last.options);
    fd.append("from_run", state.runId);
    fd.append("mask", f, f.name);
    post(fd, $("run-error"));
  });

  // ------------------------------------------------------------ a run
  let timer = null;
  function showRun(id) {
    state.runId = id; state.status = null; state.last = null;
    $("start").classList.add("hidden");
    $("run").classList.remove("hidden");
    $("run-id").textContent = id.slice(0, 8);
    for (const x of ["early", "fix", "viewer-box", "downloads"]) $(x).classList.add("hidden");
    $("run-error").textContent = "";
    $("mask-img").removeAttribute("src"); $("sheet-img").removeAttribute("src");
    $("viewer").removeAttribute("src");
    $("mask-file").value = ""; $("rerun").disabled = true;
    clearTimeout(timer);
    poll();
  }

  const fileUrl = (name) => `/api/runs/${state.runId}/files/${encodeURIComponent(name)}`;

  function render(s) {
    state.last = s; state.status = s.status;
    const badge = $("status");
    badge.textContent = s.status === "queued" && s.position ? `queued (#${s.position})` : s.status;
    badge.className = `badge ${s.status}`;
    $("bar-fill").style.width = `${Math.round(100 * s.progress)}%`;
    const begun = s.stages.map((x) => key(x.name));
    $("stages").innerHTML = "";
    for (const [k, label] of STAGES) {
      const i = begun.indexOf(k);
      if (i < 0 && OPTIONAL.includes(k) && (s.options.fit === false || s.status === "done")) continue;
      const li = document.createElement("li");
      const active = s.status === "running" && i === begun.length - 1;
      li.className = i < 0 ? "todo" : active ? "active" : s.status === "failed" && i === begun.length - 1 ? "todo" : "done";
      const secs = i >= 0 && s.stages[i].seconds != null ? ` ${s.stages[i].seconds.toFixed(1)} s` : "";
      li.textContent = label + secs;
      $("stages").appendChild(li);
    }
    $("run-error").textContent = s.error || "";
    const has = (n) => s.files.includes(n);
    if (has("mask.png") || has("preprocess.png")) {
      $("early").classList.remove("hidden");
      if (has("mask.png") && !$("mask-img").src) $("mask-img").src = fileUrl("mask.png");
      if (has("preprocess.png") && !$("sheet-img").src) $("sheet-img").src = fileUrl("preprocess.png");
    }
    if (has("mask.png")) {
      $("fix").classList.remove("hidden");
      $("mask-link").href = fileUrl("mask.png");
    }
    if (s.status === "done") {
      if (has("viewer.html")) {
        $("viewer-box").classList.remove("hidden");
        if (!$("viewer").src) $("viewer").src = fileUrl("viewer.html") + "#view=front";
      }
      $("downloads").classList.remove("hidden");
      $("file-list").innerHTML = "";
      for (const n of s.files) {
        const li = document.createElement("li"), a = document.createElement("a");
        a.href = fileUrl(n); a.textContent = n; a.setAttribute("download", n);
        li.appendChild(a); $("file-list").appendChild(li);
      }
      $("zip-link").href = `/api/runs/${state.runId}/zip`;
    }
    document.title = `hdhair: run ${s.id.slice(0, 8)} ${s.status}`;
  }

  async function poll() {
    const id = state.runId;
    try {
      const s = await api(`/api/runs/${id}`);
      if (id !== state.runId) return;
      render(s);
      if (s.status === "done" || s.status === "failed") return;
    } catch (e) {
      $("run-error").textContent = e.message;
      if (e.status === 404) return;
    }
    timer = setTimeout(poll, 600);
  }

  // ------------------------------------------------------------ start
  async function init() {
    try {
      const info = await api("/api/info");
      state.info = info;
      const box = $("formats");
      for (const f of info.formats) {
        const l = document.createElement("label"), c = document.createElement("input");
        c.type = "checkbox"; c.value = f; c.checked = info.defaults.formats.includes(f);
        l.appendChild(c); l.append(` .${f}`); box.appendChild(l);
      }
      $("strands").max = info.limits.max_strands;
      $("strands").value = info.defaults.strands;
    } catch (e) { $("start-error").textContent = `the server did not answer: ${e.message}`; }
    const m = location.pathname.match(/^\/runs\/([A-Za-z0-9_-]+)$/);
    if (m) showRun(m[1]);
  }
  window.addEventListener("popstate", () => location.reload());
  init();
})();
