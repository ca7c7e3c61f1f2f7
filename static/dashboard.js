// vecloc dashboard: the 2D tool on top of viser's client (sent by app/browser.py over viser's own
// websocket; it loads nothing and talks to the server only by pressing the dashboard's own buttons
// and filling its own boxes, which the server checks as any input).
//  - a locked top-down, north-up view (drag pans, the wheel zooms to the cursor; "3d" orbits);
//  - a scale bar in metres over the canvas;
//  - keys: space play/pause, left/right one scan; in the map editor Delete, Ctrl+Z, Ctrl+Shift+Z;
//  - 2D Pose Estimate: press at the position, drag toward the heading, release;
//  - a click on a plot fills the Plots tab's "Jump to t [s]" box with the time under the cursor.
(function () {
  if (window.__vecloc) return;
  const V = (window.__vecloc = { view: "2d", playing: false, poseMode: false, scale: null });

  function viewer() {
    const c = document.querySelector("canvas");
    for (let el = c; el; el = el.parentElement) {
      const k = Object.keys(el).find((k) => k.startsWith("__reactFiber$"));
      if (!k) continue;
      for (let f = el[k]; f; f = f.return) {
        const v = f.memoizedProps && f.memoizedProps.value;
        if (v && v.mutable && v.mutable.current && "cameraControl" in v.mutable.current) return v;
      }
    }
    return null;
  }
  function controls() {
    const v = viewer();
    return v ? v.mutable.current.cameraControl : null;
  }
  // camera-controls' actions: ROTATE 1, TRUCK 2, DOLLY 16
  function applyView() {
    const cc = controls();
    if (!cc) return false;
    const flat = V.view !== "3d";
    cc.mouseButtons.left = flat ? 2 : 1;
    cc.mouseButtons.right = 2;
    cc.mouseButtons.wheel = 16;
    cc.azimuthRotateSpeed = flat ? 0 : 1;
    cc.polarRotateSpeed = flat ? 0 : 1;
    cc.dollyToCursor = true;
    V.applied = cc;
    return true;
  }
  V.setView = function (mode) {
    V.view = mode;
    applyView();
  };

  // -- the scale bar -------------------------------------------------------------------------------
  let bar = null;
  function niceLength(m) {
    const p = Math.pow(10, Math.floor(Math.log10(m)));
    for (const k of [1, 2, 5, 10]) if (k * p >= m) return k * p;
    return 10 * p;
  }
  function drawScale() {
    const cc = controls();
    const canvas = document.querySelector("canvas");
    if (!cc || !canvas) return;
    if (cc !== V.applied) applyView(); // a new viewer (a reconnect): lock it too
    const cam = cc.camera;
    const h = canvas.clientHeight || 1;
    const mPerPx = (2 * cc.distance * Math.tan((cam.fov * Math.PI) / 360)) / h;
    const meters = niceLength(120 * mPerPx);
    const px = meters / mPerPx;
    if (!bar) {
      bar = document.createElement("div");
      bar.setAttribute("data-vecloc", "scalebar");
      bar.style.cssText =
        "position:absolute;left:16px;bottom:16px;z-index:10;pointer-events:none;font:12px sans-serif;" +
        "color:#222;background:rgba(255,255,255,0.8);padding:2px 6px;border-radius:3px";
      bar.innerHTML = '<div class="vl-bar" style="height:6px;border:2px solid #222;border-top:none"></div><span></span>';
      canvas.parentElement.appendChild(bar);
    }
    bar.querySelector(".vl-bar").style.width = px.toFixed(1) + "px";
    const label = meters >= 1 ? meters + " m" : Math.round(meters * 100) + " cm";
    bar.querySelector("span").textContent = label;
    V.scale = { m_per_px: mPerPx, bar_m: meters, bar_px: px };
  }
  setInterval(drawScale, 250);

  // -- pressing the dashboard's own controls -------------------------------------------------------
  function button(text) {
    return Array.from(document.querySelectorAll("button")).find((b) => b.textContent.trim() === text);
  }
  function press(text, onlyVisible) {
    const b = button(text);
    if (!b || b.disabled || (onlyVisible && b.offsetParent === null)) return false;
    b.click();
    return true;
  }
  function fill(labelText, value) {
    const label = Array.from(document.querySelectorAll("label")).find((l) => l.textContent.trim() === labelText);
    let box = null;
    for (let el = label; el && !box; el = el.parentElement) box = el.querySelector("input");
    if (!box) return false;
    Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set.call(box, value);
    box.dispatchEvent(new Event("input", { bubbles: true }));
    box.dispatchEvent(new Event("change", { bubbles: true }));
    return true;
  }
  V.press = press;

  function typing(t) {
    return t && (t.tagName === "INPUT" || t.tagName === "TEXTAREA" || t.tagName === "SELECT" || t.isContentEditable);
  }
  window.addEventListener(
    "keydown",
    function (e) {
      if (typing(e.target)) return;
      let done = false;
      const ctrl = e.ctrlKey || e.metaKey;
      if (e.code === "Space" && !ctrl) {
        done = press(V.playing ? "Pause" : "Play");
        if (done) V.playing = !V.playing; // at once: the server's word on it may come after the next key
      }
      else if (e.code === "ArrowRight" && !ctrl) done = press(">") || true;
      else if (e.code === "ArrowLeft" && !ctrl) done = press("<") || true;
      else if ((e.code === "Delete" || e.code === "Backspace") && !ctrl) done = press("Delete", true);
      else if (ctrl && e.code === "KeyZ" && e.shiftKey) done = press("Redo", true);
      else if (ctrl && e.code === "KeyZ") done = press("Undo", true);
      else if (e.code === "Escape" && V.poseMode) {
        V.poseMode = false;
        done = true;
      }
      if (done) {
        e.preventDefault();
        e.stopImmediatePropagation(); // viser's own arrow keys would turn the camera
      }
    },
    true,
  );

  // -- 2D Pose Estimate: press, drag toward the heading, release ------------------------------------
  let drag = null;
  let arrow = null;
  function canvasAt(e) {
    // the scene's canvas (viser stacks two at the same place; the plots' canvases are not the map)
    const c = e.target;
    if (!c || c.tagName !== "CANVAS" || c.closest(".uplot")) return null;
    return c;
  }
  function showArrow(c, d) {
    if (!arrow) {
      arrow = document.createElementNS("http://www.w3.org/2000/svg", "svg");
      arrow.setAttribute("data-vecloc", "pose-arrow");
      arrow.style.cssText = "position:absolute;left:0;top:0;width:100%;height:100%;pointer-events:none;z-index:11";
      c.parentElement.appendChild(arrow);
    }
    const r = c.getBoundingClientRect();
    const x0 = d.x0 - r.left, y0 = d.y0 - r.top, x1 = d.x1 - r.left, y1 = d.y1 - r.top;
    arrow.innerHTML =
      `<circle cx="${x0}" cy="${y0}" r="5" fill="#00a050"/>` +
      `<line x1="${x0}" y1="${y0}" x2="${x1}" y2="${y1}" stroke="#00a050" stroke-width="3"/>`;
  }
  window.addEventListener(
    "pointerdown",
    function (e) {
      const c = V.poseMode && canvasAt(e);
      if (!c) return;
      e.preventDefault();
      e.stopImmediatePropagation();
      drag = { x0: e.clientX, y0: e.clientY, x1: e.clientX, y1: e.clientY, c: c };
      showArrow(c, drag);
    },
    true,
  );
  window.addEventListener(
    "pointermove",
    function (e) {
      if (!drag) return;
      e.preventDefault();
      e.stopImmediatePropagation();
      drag.x1 = e.clientX;
      drag.y1 = e.clientY;
      showArrow(drag.c, drag);
    },
    true,
  );
  window.addEventListener(
    "pointerup",
    function (e) {
      if (!drag) return;
      e.preventDefault();
      e.stopImmediatePropagation();
      const r = drag.c.getBoundingClientRect();
      const u = (x) => ((x - r.left) / r.width).toFixed(5);
      const v = (y) => ((y - r.top) / r.height).toFixed(5);
      const text = `drag ${u(drag.x0)} ${v(drag.y0)} ${u(e.clientX)} ${v(e.clientY)}`;
      drag = null;
      V.poseMode = false;
      if (arrow) arrow.innerHTML = "";
      fill("Pose (x m, y m, heading deg)", text);
    },
    true,
  );
  // -- a click on a plot jumps to the scan at that time ---------------------------------------------
  function uplotOf(el) {
    // viser keeps each chart's uPlot instance in a React ref of the component around its .uplot div
    for (let e = el.closest(".uplot"); e; e = e.parentElement) {
      const k = Object.keys(e).find((k) => k.startsWith("__reactFiber$"));
      if (!k) continue;
      for (let f = e[k], d = 0; f && d < 30; f = f.return, d++) {
        for (let s = f.memoizedState, i = 0; s && i < 30; s = s.next, i++) {
          const v = s.memoizedState;
          if (v && v.current && typeof v.current.posToVal === "function") return v.current;
        }
      }
      return null;
    }
    return null;
  }
  window.addEventListener(
    "click",
    function (e) {
      const over = e.target && e.target.closest ? e.target.closest(".uplot .u-over") : null;
      const u = over && uplotOf(over);
      if (!u) return;
      const t = u.posToVal(e.clientX - over.getBoundingClientRect().left, "x");
      if (isFinite(t)) fill("Jump to t [s]", t.toFixed(3));
    },
    true,
  );
  applyView() || setTimeout(applyView, 500);
})();
