/* ffsm's 3-D replay of a run (ffsm view, ffsm report), drawn with three.js (global THREE).
 *
 * FfsmViewer.mount(element, data) builds one replay from the payload that
 * ffsm/results/view.py writes: body poses per display frame, the shapes fixed to
 * each body, the tool and desired frames, the paths, and the error with its
 * funnel for the small plot. Everything is in the inertial frame, z up, SI units.
 * Each mounted replay is also pushed on window.ffsmViewers, whose entries expose
 * frame, time, playing, play(), pause(), seek(k), state(), only(what), camera(), render() and firstRenderMs
 * (tests drive them). A run that captured a target carries its poses (drawn free before t_c, on the tool after)
 * and the events marked on the time bar and the plot (t_c).
 */
(function () {
  "use strict";

  function decode(s, Type) {
    const bin = atob(s);
    const u8 = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) u8[i] = bin.charCodeAt(i);
    return new Type(u8.buffer);
  }

  function el(tag, cls, parent, text) {
    const e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined) e.textContent = text;
    if (parent) parent.appendChild(e);
    return e;
  }

  function hasWebGL() {
    try {
      const c = document.createElement("canvas");
      return !!(c.getContext("webgl2") || c.getContext("webgl"));
    } catch (e) {
      return false;
    }
  }

  function fmtTime(t) {
    return t.toFixed(2) + " s";
  }

  // ------------------------------------------------------------------ the small plot: e_k in its funnel
  // y on a symmetric-log scale, linear within ±ρ∞ (as the GIF's panels), so that the funnel's
  // opening and its steady state both show. Each row is its label's strip, then the plot below it (so that
  // the label covers neither a number nor the funnel), and at least ROW_MIN px tall: the canvas grows with
  // the components (six rows in 300 px left ±ρ∞ a few px from 0, with no room for their numbers).
  const ROW_MIN = 76, LABEL_H = 12, TICK_GAP = 11;
  function Plot(canvas, p, events) {
    events = events || [];
    const m = p.components.length;
    const t = decode(p.t, Float32Array);
    const e = decode(p.e, Float32Array);
    const lo = decode(p.lower, Float32Array);
    const hi = decode(p.upper, Float32Array);
    const n = t.length;
    const t0 = n ? t[0] : 0, t1 = n > 1 ? t[n - 1] : t0 + 1;
    let bg = null, w = 0, h = 0, dpr = 1;
    const pad = { l: 46, r: 8, t: 6, b: 18 };
    let yTicks = [], labels = [];
    canvas.style.height = Math.max(300, pad.t + pad.b + m * ROW_MIN) + "px";

    // a tick's number: two significant digits, a power of ten as 1e−3
    function tickText(y) {
      if (y === 0) return "0";
      const a = Math.abs(y);
      const s = a >= 0.01 && a < 1000 ? String(+a.toPrecision(2)) : a.toExponential(0).replace("e-", "e−").replace("e+", "e");
      return (y < 0 ? "−" : "") + s;
    }
    // the values to number on a row: ±ρ∞, 0 and the powers of ten above ρ∞ up to the largest |y| drawn,
    // the most telling first; a label is kept where it is at least TICK_GAP px from those already kept
    function rowTicks(k, Y, rowTop, rowH) {
      const cand = [0, Y.c];
      const hiDec = Math.floor(Math.log10(1.1 * (Y.top || Y.c)));
      for (let d = hiDec; d > Math.log10(Y.c) + 1e-9; d--) cand.push(Math.pow(10, d));
      const order = [Y.c, -Y.c, 0, cand[2], -cand[2], ...cand.slice(3)].filter((v) => Number.isFinite(v));
      const kept = [];
      for (const v of order) {
        const py = Y.f(v);
        if (py < rowTop + 4 || py > rowTop + rowH - 2) continue;
        if (kept.some((o) => Math.abs(o.y - py) < TICK_GAP || o.value === v)) continue;
        kept.push({ component: p.components[k], value: v, y: py, text: tickText(v) });
      }
      return kept;
    }

    function col(k, arr, i) { return arr[i * m + k]; }
    function yMap(k, rowTop, rowH) {
      const c = p.rho_inf[k] > 0 ? p.rho_inf[k] : 1e-3;
      let top = 0;
      for (let i = 0; i < n; i++) top = Math.max(top, Math.abs(col(k, hi, i)), Math.abs(col(k, lo, i)), Math.abs(col(k, e, i)));
      const f = (y) => Math.sign(y) * Math.log10(1 + Math.abs(y) / c);
      const fmax = f(1.1 * (top || c));
      return { f: (y) => rowTop + rowH / 2 - (f(y) / fmax) * (rowH / 2 - 2), c: c, top: top };
    }
    function xMap(tt) { return pad.l + (tt - t0) / (t1 - t0) * (w - pad.l - pad.r); }

    function drawStatic() {
      dpr = window.devicePixelRatio || 1;
      w = canvas.clientWidth; h = canvas.clientHeight;
      canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
      bg = document.createElement("canvas");
      bg.width = canvas.width; bg.height = canvas.height;
      const g = bg.getContext("2d");
      g.scale(dpr, dpr);
      g.font = "10px sans-serif";
      const rowH = (h - pad.t - pad.b) / Math.max(m, 1);
      yTicks = []; labels = [];
      for (let k = 0; k < m; k++) {
        const top = pad.t + k * rowH + LABEL_H, areaH = rowH - LABEL_H; // the plot, below the label's strip
        const Y = yMap(k, top, areaH);
        // funnel band
        g.fillStyle = "rgba(158,202,225,0.55)";
        g.beginPath();
        for (let i = 0; i < n; i++) g.lineTo(xMap(t[i]), Y.f(col(k, hi, i)));
        for (let i = n - 1; i >= 0; i--) g.lineTo(xMap(t[i]), Y.f(col(k, lo, i)));
        g.closePath(); g.fill();
        g.strokeStyle = "#3182bd"; g.lineWidth = 0.8;
        for (const arr of [hi, lo]) {
          g.beginPath();
          for (let i = 0; i < n; i++) g.lineTo(xMap(t[i]), Y.f(col(k, arr, i)));
          g.stroke();
        }
        // ±ρ∞ and zero
        g.setLineDash([4, 3]); g.strokeStyle = "#666";
        for (const s of [-1, 1]) {
          g.beginPath(); g.moveTo(pad.l, Y.f(s * Y.c)); g.lineTo(w - pad.r, Y.f(s * Y.c)); g.stroke();
        }
        g.setLineDash([]);
        g.strokeStyle = "#bbb"; g.beginPath(); g.moveTo(pad.l, Y.f(0)); g.lineTo(w - pad.r, Y.f(0)); g.stroke();
        // the whole error, faint (the part up to now is drawn on top in each frame)
        g.strokeStyle = "#c8c8c8"; g.lineWidth = 1;
        g.beginPath();
        for (let i = 0; i < n; i++) g.lineTo(xMap(t[i]), Y.f(col(k, e, i)));
        g.stroke();
        g.fillStyle = "#222";
        g.fillText("e_" + p.components[k] + " [" + p.units[k] + "]", pad.l + 3, top - 3);
        labels.push({ component: p.components[k], baseline: top - 3 });
        g.fillStyle = "#666";
        g.textAlign = "right";
        g.fillText("±ρ∞", w - pad.r - 2, Y.f(Y.c) - 2);
        // the y axis: its numbers (symmetric-log scale, so each is labelled where it falls)
        g.strokeStyle = "#888"; g.lineWidth = 1;
        g.beginPath(); g.moveTo(pad.l, top + 2); g.lineTo(pad.l, top + areaH - 2); g.stroke();
        g.fillStyle = "#444";
        for (const tk of rowTicks(k, Y, top, areaH)) {
          g.beginPath(); g.moveTo(pad.l - 3, tk.y); g.lineTo(pad.l, tk.y); g.stroke();
          g.fillText(tk.text, pad.l - 4, tk.y + 3);
          yTicks.push(tk);
        }
        g.textAlign = "left";
      }
      drawEvents(g);
      g.fillStyle = "#444";
      g.fillText(fmtTime(t0), pad.l, h - 4); // as the time bar writes them
      g.textAlign = "right";
      g.fillText(fmtTime(t1), w - pad.r, h - 4);
      g.textAlign = "left";
    }

    function draw(now) {
      if (!bg || canvas.clientWidth !== w || canvas.clientHeight !== h) drawStatic();
      const g = canvas.getContext("2d");
      g.setTransform(1, 0, 0, 1, 0, 0);
      g.clearRect(0, 0, canvas.width, canvas.height);
      g.drawImage(bg, 0, 0);
      g.scale(dpr, dpr);
      const rowH = (h - pad.t - pad.b) / Math.max(m, 1);
      let last = 0;
      while (last + 1 < n && t[last + 1] <= now) last++;
      for (let k = 0; k < m; k++) {
        const Y = yMap(k, pad.t + k * rowH + LABEL_H, rowH - LABEL_H);
        g.strokeStyle = "#111"; g.lineWidth = 1.2;
        g.beginPath();
        for (let i = 0; i <= last; i++) g.lineTo(xMap(t[i]), Y.f(col(k, e, i)));
        g.stroke();
        if (n) {
          g.fillStyle = "#d62728";
          g.beginPath(); g.arc(xMap(t[last]), Y.f(col(k, e, last)), 3, 0, 2 * Math.PI); g.fill();
        }
      }
      g.strokeStyle = "rgba(214,39,40,0.6)"; g.lineWidth = 1;
      g.beginPath(); g.moveTo(xMap(now), pad.t); g.lineTo(xMap(now), h - pad.b); g.stroke();
    }

    function drawEvents(g) { // a dashed line and its label at each event (the capture's t_c)
      g.strokeStyle = "#8a4b08"; g.fillStyle = "#8a4b08"; g.lineWidth = 1; g.setLineDash([3, 3]);
      for (const ev of events) {
        const x = xMap(ev.t);
        g.beginPath(); g.moveTo(x, pad.t); g.lineTo(x, h - pad.b); g.stroke();
        g.fillText(ev.label, x + 2, h - pad.b - 2);
      }
      g.setLineDash([]);
    }

    function timeAt(x) {
      return t0 + Math.min(1, Math.max(0, (x - pad.l) / (w - pad.l - pad.r))) * (t1 - t0);
    }
    return { draw: draw, timeAt: timeAt, reset: () => { bg = null; }, ticks: () => yTicks.slice(),
             labels: () => labels.slice() };
  }

  // ------------------------------------------------------------------ the 3-D scene
  function material(rgba, flat) {
    return new THREE.MeshStandardMaterial({
      color: new THREE.Color(rgba[0], rgba[1], rgba[2]), roughness: 0.65, metalness: 0.1,
      flatShading: !!flat, transparent: rgba[3] < 1, opacity: rgba[3], side: THREE.DoubleSide,
    });
  }

  function shapeObject(s) {
    let geo;
    if (s.kind === "mesh") {
      geo = new THREE.BufferGeometry();
      geo.setAttribute("position", new THREE.BufferAttribute(decode(s.vertices, Float32Array), 3));
      geo.setIndex(new THREE.BufferAttribute(decode(s.faces, s.index32 ? Uint32Array : Uint16Array), 1));
      geo.computeVertexNormals();
    } else if (s.kind === "box") {
      geo = new THREE.BoxGeometry(s.size[0], s.size[1], s.size[2]);
    } else if (s.kind === "cylinder") {
      geo = new THREE.CylinderGeometry(s.size[0], s.size[0], s.size[1], 24).rotateX(Math.PI / 2);
    } else if (s.kind === "capsule") {
      geo = new THREE.CapsuleGeometry(s.size[0], s.size[1], 6, 16).rotateX(Math.PI / 2);
    } else {
      geo = new THREE.SphereGeometry(s.size[0], 20, 14);
    }
    const mesh = new THREE.Mesh(geo, material(s.color, s.kind === "mesh"));
    mesh.matrixAutoUpdate = false;
    mesh.matrix.fromArray(s.pose);
    mesh.name = s.name || s.kind;
    return mesh;
  }

  function axes(size, light) {
    const a = new THREE.AxesHelper(size);
    if (light) {
      a.setColors(new THREE.Color(1, 0.6, 0.6), new THREE.Color(0.6, 0.9, 0.6), new THREE.Color(0.6, 0.7, 1));
    }
    a.material.depthTest = false;
    a.renderOrder = 2;
    return a;
  }

  function polyline(points, n, color, dashed) {
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(points, 3));
    g.setDrawRange(0, n);
    const mat = dashed
      ? new THREE.LineDashedMaterial({ color: color, dashSize: 0.02, gapSize: 0.015 })
      : new THREE.LineBasicMaterial({ color: color });
    const line = new THREE.Line(g, mat);
    if (dashed) line.computeLineDistances();
    return line;
  }

  // an arrow along the group's +y from its origin: a shaft and a head (cylinders; the bundled three.js has no
  // ArrowHelper), set to a direction and a length by setArrow
  function arrowObject(rgba, radius) {
    const g = new THREE.Group(), mat = material(rgba, true);
    mat.depthTest = false; // drawn over the base's box, which it starts inside
    const shaft = new THREE.Mesh(new THREE.CylinderGeometry(radius, radius, 1, 12), mat);
    const head = new THREE.Mesh(new THREE.CylinderGeometry(0, 2.5 * radius, 1, 16), mat);
    shaft.name = "shaft"; head.name = "head";
    shaft.renderOrder = head.renderOrder = 10;
    g.add(shaft); g.add(head);
    g.userData.radius = radius;
    return g;
  }
  function setArrow(g, dx, dy, dz, len) {
    const r = g.userData.radius, headLen = Math.min(0.3 * len, 8 * r), shaftLen = len - headLen;
    const [shaft, head] = g.children;
    shaft.scale.set(1, shaftLen, 1); shaft.position.set(0, shaftLen / 2, 0);
    head.scale.set(1, headLen, 1); head.position.set(0, shaftLen + headLen / 2, 0);
    g.quaternion.setFromUnitVectors(new THREE.Vector3(0, 1, 0), new THREE.Vector3(dx, dy, dz));
  }
  function setPose(obj, arr, off) {
    obj.position.set(arr[off], arr[off + 1], arr[off + 2]);
    obj.quaternion.set(arr[off + 3], arr[off + 4], arr[off + 5], arr[off + 6]);
  }

  function mount(root, data) {
    root.classList.add("fv");
    const head = el("div", "fv-head", root);
    el("span", "fv-title", head, data.title || "");
    if (data.subtitle) el("span", "fv-sub", head, data.subtitle);
    const main = el("div", "fv-main", root);
    const stage = el("div", "fv-stage", main);
    const side = el("div", "fv-side", main);
    const plotCanvas = el("canvas", "fv-plot", side);
    el("div", "fv-caption", side, "error in its funnel (linear within ±ρ∞); click to seek");
    const legend = el("div", "fv-legend", side);
    for (const [c, txt] of [["#d62728", "tool path"], ["#777", "desired path (dashed)"], ["#2b6cb0", "base CoM path"],
                            ["#999", "axes: x red, y green, z blue; desired frame paler"],
                            ...(data.arrows || []).map((a) => [ // the arrows from the base, each with its scale
                              "rgb(" + a.color.slice(0, 3).map((x) => Math.round(255 * x)).join(",") + ")", a.label])]) {
      const row = el("div", "fv-leg", legend);
      el("span", "fv-sw", row).style.background = c;
      el("span", "", row, txt);
    }
    const bar = el("div", "fv-bar", root);
    const play = el("button", "fv-play", bar, "▶ play");
    play.type = "button";
    const track = el("div", "fv-track", bar);
    track.style.cssText = "position:relative;flex:1;display:flex;align-items:center;min-width:80px";
    const slider = el("input", "fv-slider", track);
    slider.type = "range";
    slider.style.flex = "1";
    const clock = el("span", "fv-clock", bar);
    const speed = el("select", "fv-speed", bar);
    for (const s of [0.25, 0.5, 1, 2, 5]) {
      const o = el("option", "", speed, s + "×");
      o.value = String(s);
      if (s === data.speed) o.selected = true;
    }
    const counter = el("span", "fv-frame", bar);
    const notes = el("ul", "fv-notes", root);
    for (const n of data.notes || []) el("li", "", notes, n);

    const F = data.frames.count, B = data.frames.bodies;
    const times = decode(data.frames.t, Float32Array);
    const bodyPose = decode(data.frames.body_pose, Float32Array); // F × B × 7 (p, quat xyzw)
    const toolPose = decode(data.frames.tool_pose, Float32Array); // F × 7
    const desired = data.frames.desired_pose ? decode(data.frames.desired_pose, Float32Array) : null; // F × 7
    const toolPath = decode(data.paths.tool, Float32Array);
    const desPath = decode(data.paths.desired, Float32Array);
    const pathT = decode(data.paths.t, Float32Array);
    const basePath = decode(data.paths.base, Float32Array);
    slider.min = 0; slider.max = Math.max(0, F - 1); slider.step = 1; slider.value = 0;
    const events = data.events || [];
    const t0 = times[0] || 0, t1 = F > 1 ? times[F - 1] : t0 + 1;
    for (const ev of events) { // a mark on the time bar at the event (the thumb's centre travels 8 px in)
      const frac = Math.min(1, Math.max(0, (ev.t - t0) / (t1 - t0)));
      const mark = el("span", "fv-mark", track, ev.label);
      mark.title = ev.label + " = " + fmtTime(ev.t);
      mark.style.cssText = "position:absolute;top:-0.9em;font-size:10px;" + // its left edge at the time
        "color:#8a4b08;pointer-events:none;border-left:2px solid #8a4b08;padding-left:2px;line-height:1.6em;" +
        "left:calc(8px + " + frac + " * (100% - 16px))";
    }
    const target = data.target || null;
    const targetPose = target ? decode(target.pose, Float32Array) : null; // F × 7

    const api = { frame: -1, time: times[0] || 0, playing: false, nFrames: F, webgl: false, renders: 0, element: root };
    const plot = data.plot ? Plot(plotCanvas, data.plot, events) : null;
    if (!plot) plotCanvas.remove();
    api.plotTicks = () => (plot ? plot.ticks() : []); // the y-axis numbers of the small plot (tests read them)
    api.plotLabels = () => (plot ? plot.labels() : []); // each row's label, with its text's baseline

    let renderer = null, scene, camera, controls, nodes = [], tool, des, trail, baseTrail, stick = null, tgt = null;
    const arrowData = (data.arrows || []).map((a) => ({ name: a.name, color: a.color, v: decode(a.vectors, Float32Array),
                                                        offset: a.offset || [0, 0, 0] }));
    const arrowObjs = [];
    let onlyWhat = null; // what api.only() draws (null: everything)
    let props = []; // what is neither a body, the tool nor the target: grid, axes, paths (hidden by only())
    if (hasWebGL()) {
      scene = new THREE.Scene();
      scene.background = new THREE.Color(0xf7f8fa);
      renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
      renderer.setPixelRatio(window.devicePixelRatio || 1);
      stage.appendChild(renderer.domElement);
      api.webgl = true;
      scene.add(new THREE.HemisphereLight(0xffffff, 0x8090a0, 1.6));
      const sun = new THREE.DirectionalLight(0xffffff, 1.6);
      sun.position.set(2, -3, 4);
      scene.add(sun);
      const L = data.scale;
      for (let b = 0; b < B; b++) {
        const g = new THREE.Group();
        g.name = data.body_names[b];
        nodes.push(g);
        scene.add(g);
      }
      for (const s of data.shapes) nodes[s.body].add(shapeObject(s));
      if (nodes.length) nodes[0].add(axes(data.base_axes, false));
      if (target) {
        tgt = new THREE.Group(); tgt.name = target.name;
        for (const s of target.shapes) tgt.add(shapeObject(s));
        tgt.add(axes(target.axes, false));
        scene.add(tgt);
      }
      for (const a of arrowData) { // from the base: the wheels' momentum, the thrust (already scaled to metres)
        const h = arrowObject(a.color, 0.012 * L);
        h.name = a.name;
        arrowObjs.push(h); props.push(h); scene.add(h);
      }
      tool = new THREE.Group(); tool.add(axes(0.35 * L, false)); scene.add(tool);
      if (desired) {
        des = new THREE.Group(); des.add(axes(0.35 * L, true));
        const dot = new THREE.Mesh(new THREE.SphereGeometry(0.04 * L, 16, 10),
                                   new THREE.MeshStandardMaterial({ color: 0x2ca02c }));
        des.add(dot); scene.add(des);
      }
      const desLine = polyline(desPath, desPath.length / 3, 0x777777, true); scene.add(desLine);
      trail = polyline(toolPath, 0, 0xd62728, false); scene.add(trail);
      baseTrail = polyline(basePath, 0, 0x2b6cb0, false); scene.add(baseTrail);
      props.push(tool, desLine, trail, baseTrail);
      if (des) props.push(des);
      if (data.stick) { // no model: a stick from the base to the tool
        stick = polyline(new Float32Array(6), 2, 0x333333, false);
        scene.add(stick);
      }
      // fixed view framing every frame: the box of the paths and the base's path, grown by the arm's size
      const box = new THREE.Box3();
      for (const arr of [toolPath, desPath, basePath]) {
        for (let i = 0; i + 2 < arr.length; i += 3) box.expandByPoint(new THREE.Vector3(arr[i], arr[i + 1], arr[i + 2]));
      }
      for (let f = 0; f < F; f += Math.max(1, Math.floor(F / 50))) {
        for (let b = 0; b < B; b++) {
          const o = (f * B + b) * 7;
          box.expandByPoint(new THREE.Vector3(bodyPose[o], bodyPose[o + 1], bodyPose[o + 2]));
        }
        if (targetPose) box.expandByPoint(new THREE.Vector3(targetPose[f * 7], targetPose[f * 7 + 1], targetPose[f * 7 + 2]));
      }
      box.expandByScalar(0.6 * L);
      const centre = box.getCenter(new THREE.Vector3());
      const radius = Math.max(box.getBoundingSphere(new THREE.Sphere()).radius, 0.1);
      const grid = new THREE.GridHelper(2 * radius, 20, 0xb0b8c0, 0xd8dde2);
      grid.rotation.x = Math.PI / 2; // the inertial x-y plane
      grid.position.set(centre.x, centre.y, box.min.z);
      scene.add(grid);
      const origin = axes(0.5 * L, false); // the inertial frame at its origin
      scene.add(origin);
      props.push(grid, origin);
      camera = new THREE.PerspectiveCamera(40, 1, radius / 100, radius * 20);
      camera.up.set(0, 0, 1);
      const dir = new THREE.Vector3(data.view[0], data.view[1], data.view[2]).normalize();
      camera.position.copy(centre).addScaledVector(dir, 2.4 * radius);
      controls = new THREE.OrbitControls(camera, renderer.domElement);
      controls.target.copy(centre);
      controls.update();
      controls.addEventListener("change", () => { dirty = true; });
    } else {
      el("div", "fv-nogl", stage, "This browser has no WebGL: the 3-D view is not drawn (the plot and the time line still work).");
    }

    let dirty = true;
    function render() { // draw now (the drawing buffer is kept: what a screenshot or readPixels sees)
      if (!renderer) return;
      renderer.render(scene, camera);
      if (!api.renders) api.firstRenderMs = performance.now(); // since the page's navigation started
      api.renders++;
      dirty = false;
    }
    function resize() {
      if (!renderer) return;
      const w = Math.max(stage.clientWidth, 10), h = Math.max(stage.clientHeight, 10);
      if (renderer.domElement.width === Math.round(w * renderer.getPixelRatio()) &&
          renderer.domElement.height === Math.round(h * renderer.getPixelRatio()) && api.renders) return;
      renderer.setSize(w, h, true);
      camera.aspect = w / h;
      camera.updateProjectionMatrix();
      if (plot) plot.reset();
      render(); // a resized canvas is cleared: draw it again at once, not at the next animation frame
    }
    if (window.ResizeObserver) new ResizeObserver(resize).observe(stage);

    function show(k) {
      k = Math.max(0, Math.min(F - 1, k | 0));
      if (k === api.frame) return;
      api.frame = k;
      api.time = times[k];
      slider.value = k;
      clock.textContent = "t = " + fmtTime(times[k]) + " / " + fmtTime(times[F - 1]);
      counter.textContent = "frame " + (k + 1) + "/" + F;
      root.dataset.frame = String(k);
      if (renderer) {
        for (let b = 0; b < B; b++) setPose(nodes[b], bodyPose, (k * B + b) * 7);
        setPose(tool, toolPose, k * 7);
        if (tgt) setPose(tgt, targetPose, k * 7);
        if (des) setPose(des, desired, k * 7);
        arrowObjs.forEach((h, i) => {
          const v = arrowData[i].v, len = Math.hypot(v[k * 3], v[k * 3 + 1], v[k * 3 + 2]);
          // its origin: the base's, moved by its offset (base frame: the thrust's at the base's CoM) turned as the base
          const o = new THREE.Vector3(...arrowData[i].offset).applyQuaternion(nodes[0].quaternion);
          h.position.set(bodyPose[k * B * 7] + o.x, bodyPose[k * B * 7 + 1] + o.y, bodyPose[k * B * 7 + 2] + o.z);
          h.visible = len > 1e-6 && onlyWhat === null;
          if (len > 1e-6) setArrow(h, v[k * 3] / len, v[k * 3 + 1] / len, v[k * 3 + 2] / len, len);
        });
        let upto = 0;
        while (upto + 1 < pathT.length && pathT[upto + 1] <= times[k]) upto++;
        trail.geometry.setDrawRange(0, upto + 1);
        baseTrail.geometry.setDrawRange(0, upto + 1);
        if (stick) {
          const a = stick.geometry.attributes.position.array;
          a.set([bodyPose[k * B * 7], bodyPose[k * B * 7 + 1], bodyPose[k * B * 7 + 2],
                 toolPose[k * 7], toolPose[k * 7 + 1], toolPose[k * 7 + 2]]);
          stick.geometry.attributes.position.needsUpdate = true;
        }
        dirty = true;
      }
      if (plot) plot.draw(times[k]);
    }

    const dtFrame = F > 1 ? (times[F - 1] - times[0]) / (F - 1) : 1;
    let simTime = times[0] || 0, last = null;
    function frameAt(tt) { return Math.round((tt - times[0]) / dtFrame); }
    function setPlaying(on) {
      api.playing = on;
      play.textContent = on ? "❚❚ pause" : "▶ play";
      last = null;
      if (on && api.frame >= F - 1) { simTime = times[0]; show(0); }
    }
    api.play = () => setPlaying(true);
    api.pause = () => setPlaying(false);
    api.seek = (k) => { simTime = times[Math.max(0, Math.min(F - 1, k | 0))]; show(k); };
    api.state = () => {
      const k = Math.max(api.frame, 0);
      return {
        frame: api.frame, time: api.time, playing: api.playing, webgl: api.webgl, renders: api.renders,
        tool: Array.from(toolPose.slice(k * 7, k * 7 + 3)),
        scene_tool: tool ? [tool.position.x, tool.position.y, tool.position.z] : null,
        scene_base: nodes.length ? [nodes[0].position.x, nodes[0].position.y, nodes[0].position.z] : null,
        scene_target: tgt ? [tgt.position.x, tgt.position.y, tgt.position.z] : null,
        arrows: arrowObjs.map((h, i) => {
          const v = arrowData[i].v;
          const d = new THREE.Vector3(0, 1, 0).applyQuaternion(h.quaternion), [shaft, head] = h.children;
          return { name: h.name, visible: h.visible, origin: [h.position.x, h.position.y, h.position.z],
                   vector: [v[k * 3], v[k * 3 + 1], v[k * 3 + 2]], drawn_direction: [d.x, d.y, d.z],
                   drawn_length: shaft.scale.y + head.scale.y };
        }),
        meshes: nodes.reduce((s, g) => s + g.children.filter((c) => c.isMesh).length, 0),
        events: events.map((ev) => ev.t),
      };
    };
    // for tests and screenshots: draw only some objects — "target", "base" (body 0), "arm" (the other bodies),
    // a body's name, "shape:NAME" (the shapes of that name), or null for everything — and the camera that
    // projects them
    api.only = (what) => {
      if (!renderer) return;
      onlyWhat = what;
      const shape = what && what.startsWith("shape:") ? what.slice(6) : null;
      for (let b = 0; b < B; b++) {
        nodes[b].visible = what === null || shape !== null || (what === "base" && b === 0) ||
          (what === "arm" && b > 0) || what === data.body_names[b];
        for (const c of nodes[b].children) c.visible = c.type === "AxesHelper" ? what === null : shape === null || c.name === shape;
      }
      for (const o of props) o.visible = what === null;
      if (stick) stick.visible = what === null;
      if (tgt) tgt.visible = what === null || what === "target";
      if (tgt) for (const c of tgt.children) if (c.type === "AxesHelper") c.visible = what === null;
      render();
    };
    api.camera = () => renderer ? {
      view: camera.matrixWorldInverse.elements.slice(), projection: camera.projectionMatrix.elements.slice(),
      width: renderer.domElement.width, height: renderer.domElement.height, // the drawing buffer's pixels
    } : null;
    api.render = render;
    play.addEventListener("click", () => setPlaying(!api.playing));
    slider.addEventListener("input", () => { api.pause(); api.seek(parseInt(slider.value, 10)); });
    plotCanvas.addEventListener("click", (ev) => {
      if (!plot) return;
      const r = plotCanvas.getBoundingClientRect();
      api.pause();
      api.seek(frameAt(plot.timeAt(ev.clientX - r.left)));
    });
    root.tabIndex = 0;
    root.addEventListener("keydown", (ev) => {
      if (ev.key === " ") { setPlaying(!api.playing); ev.preventDefault(); }
      if (ev.key === "ArrowRight") { api.pause(); api.seek(api.frame + 1); }
      if (ev.key === "ArrowLeft") { api.pause(); api.seek(api.frame - 1); }
    });

    function tick(now) {
      if (api.playing) {
        if (last !== null) simTime += ((now - last) / 1000) * parseFloat(speed.value);
        last = now;
        if (simTime >= times[F - 1]) { simTime = times[F - 1]; show(F - 1); setPlaying(false); } else show(frameAt(simTime));
      }
      if (renderer && dirty) render();
      requestAnimationFrame(tick);
    }
    resize();
    show(0);
    render(); // the first frame now, while the page loads: not left to an animation frame that may come late
    requestAnimationFrame(tick);
    (window.ffsmViewers = window.ffsmViewers || []).push(api);
    return api;
  }

  window.FfsmViewer = { mount: mount };
})();

/* Mount every replay of the page: an element with data-replay="ID" holds a .fv-host and names the
 * JSON script element with that id (its payload). Inside a closed details element it is mounted
 * when opened, so that a report with many runs opens quickly. */
(function () {
  "use strict";
  function mountAll() {
    document.querySelectorAll("[data-replay]").forEach(function (box) {
      function go() {
        if (box.dataset.mounted) return;
        box.dataset.mounted = "1";
        const data = JSON.parse(document.getElementById(box.dataset.replay).textContent);
        window.FfsmViewer.mount(box.querySelector(".fv-host"), data);
      }
      if (box.tagName !== "DETAILS" || box.open) go();
      else box.addEventListener("toggle", function () { if (box.open) go(); });
    });
  }
  window.FfsmViewer.mountAll = mountAll;
})();
