// An emulated WebXR headset with one controller, at the level of the WebXR Device API, for a
// browser that has no immersive session to offer (headless Chromium, no headset). Injected
// before the page's own scripts run, it answers the calls the console makes the way a device
// would, and lets the test hold the controller: `window.__xr.setGrip(pose, trigger, squeeze)`.
//
// What it does not emulate is the compositor: the layer's framebuffer is the canvas's own
// default framebuffer, split into a left and a right half, and `__xr.capture()` reads it back
// right after a frame's callbacks, where a headset's compositor would take it.
(() => {
  "use strict";

  // Per eye, pixels; the canvas is made two eyes wide.
  const EYE_WIDTH = 640;
  const EYE_HEIGHT = 480;
  const IPD_M = 0.064;
  const FRAME_MS = 1000 / 60;

  const point = (x, y, z, w) => new DOMPointReadOnly(x, y, z, w);

  // Rotates vector v by unit quaternion q (both {x, y, z[, w]}).
  function rotate(q, v) {
    const tx = 2 * (q.y * v.z - q.z * v.y);
    const ty = 2 * (q.z * v.x - q.x * v.z);
    const tz = 2 * (q.x * v.y - q.y * v.x);
    return {
      x: v.x + q.w * tx + (q.y * tz - q.z * ty),
      y: v.y + q.w * ty + (q.z * tx - q.x * tz),
      z: v.z + q.w * tz + (q.x * ty - q.y * tx),
    };
  }
  const multiply = (a, b) => ({
    x: a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
    y: a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
    z: a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
    w: a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
  });

  class RigidTransform {
    constructor(position = {}, orientation = {}) {
      const p = { x: position.x ?? 0, y: position.y ?? 0, z: position.z ?? 0 };
      let q = { x: orientation.x ?? 0, y: orientation.y ?? 0, z: orientation.z ?? 0, w: orientation.w ?? 1 };
      const n = Math.hypot(q.x, q.y, q.z, q.w);
      q = { x: q.x / n, y: q.y / n, z: q.z / n, w: q.w / n };
      this.position = point(p.x, p.y, p.z, 1);
      this.orientation = point(q.x, q.y, q.z, q.w);
    }
    // Column-major, as WebGL takes it.
    get matrix() {
      const { x, y, z, w } = this.orientation;
      const p = this.position;
      return new Float32Array([
        1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w), 0,
        2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w), 0,
        2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y), 0,
        p.x, p.y, p.z, 1,
      ]);
    }
    get inverse() {
      const o = this.orientation;
      const q = { x: -o.x, y: -o.y, z: -o.z, w: o.w };
      const p = rotate(q, this.position);
      return new RigidTransform({ x: -p.x, y: -p.y, z: -p.z }, q);
    }
    // this ∘ other: other's coordinates mapped into this one's parent.
    then(other) {
      const p = rotate(this.orientation, other.position);
      return new RigidTransform(
        { x: this.position.x + p.x, y: this.position.y + p.y, z: this.position.z + p.z },
        multiply(this.orientation, other.orientation),
      );
    }
  }

  // A space is where something is in the tracking origin's frame, asked each frame.
  class Space extends EventTarget {
    constructor(where, tracked = () => true) { super(); this._where = where; this._tracked = tracked; }
  }
  class ReferenceSpace extends Space {
    getOffsetReferenceSpace(offset) {
      const base = this._where;
      return new ReferenceSpace(() => base().then(offset));
    }
  }

  const device = {
    head: new RigidTransform(),
    grip: new RigidTransform({ x: 0.2, y: -0.3, z: -0.3 }),
    buttons: [false, false],
    tracked: true,
    session: null,
    frames: 0,
    captures: [],
  };

  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2);
    const nf = 1 / (near - far);
    return new Float32Array([
      f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0,
    ]);
  }

  class View {
    constructor(eye, transform, near, far) {
      this.eye = eye;
      this.transform = transform;
      this.projectionMatrix = perspective(Math.PI / 2, EYE_WIDTH / EYE_HEIGHT, near, far);
      this.recommendedViewportScale = null;
    }
    requestViewportScale() {}
  }

  class Pose {
    constructor(transform) { this.transform = transform; this.emulatedPosition = false; }
  }

  class Frame {
    constructor(session) { this.session = session; this._active = true; }
    _check() {
      if (!this._active) throw new DOMException("the frame is no longer active", "InvalidStateError");
    }
    getPose(space, base) {
      this._check();
      if (!space._tracked() || !base._tracked()) return null;
      return new Pose(base._where().inverse.then(space._where()));
    }
    getViewerPose(base) {
      this._check();
      const head = base._where().inverse.then(device.head);
      const { depthNear, depthFar } = this.session.renderState;
      const eye = (dx) => head.then(new RigidTransform({ x: dx }));
      const pose = new Pose(head);
      pose.views = Object.freeze([
        new View("left", eye(-IPD_M / 2), depthNear, depthFar),
        new View("right", eye(IPD_M / 2), depthNear, depthFar),
      ]);
      return pose;
    }
  }

  // The xr-standard mapping: 0 trigger, 1 squeeze, 2 touchpad, 3 thumbstick.
  const button = (pressed) => ({ pressed, touched: pressed, value: pressed ? 1 : 0 });
  const controller = {
    handedness: "right",
    targetRayMode: "tracked-pointer",
    profiles: ["generic-trigger-squeeze-thumbstick"],
    targetRaySpace: new Space(() => device.grip, () => device.tracked),
    gripSpace: new Space(() => device.grip, () => device.tracked),
    hand: null,
    gamepad: {
      id: "",
      index: -1,
      connected: true,
      mapping: "xr-standard",
      axes: [0, 0, 0, 0],
      hapticActuators: [],
      get timestamp() { return performance.now(); },
      get buttons() {
        return [button(device.buttons[0]), button(device.buttons[1]), button(false), button(false)];
      },
    },
  };

  class Session extends EventTarget {
    constructor(mode) {
      super();
      this.mode = mode;
      this.visibilityState = "visible";
      this.environmentBlendMode = "opaque";
      this.interactionMode = "world-space";
      this.inputSources = Object.freeze([controller]);
      this.renderState = Object.freeze({ baseLayer: null, depthNear: 0.1, depthFar: 1000, inlineVerticalFieldOfView: null, layers: [] });
      this.onend = null;
      this._pending = null;
      this._callbacks = [];
      this._next = 1;
      this._ended = false;
      this._timer = setTimeout(() => this._frame(), FRAME_MS);
      // A headset reports its controllers once the session runs.
      queueMicrotask(() => {
        const ev = new Event("inputsourceschange");
        ev.session = this; ev.added = [controller]; ev.removed = [];
        this.dispatchEvent(ev);
      });
    }
    requestReferenceSpace(type) {
      if (this._ended) return Promise.reject(new DOMException("session ended", "InvalidStateError"));
      if (type === "viewer") return Promise.resolve(new ReferenceSpace(() => device.head));
      if (type === "local" || type === "local-floor") {
        const origin = new RigidTransform({ y: type === "local-floor" ? -1.6 : 0 });
        return Promise.resolve(new ReferenceSpace(() => origin));
      }
      return Promise.reject(new DOMException(`reference space ${type} is not supported`, "NotSupportedError"));
    }
    // As the spec has it, the new state applies from the next frame on.
    updateRenderState(state = {}) {
      if (this._ended) throw new DOMException("session ended", "InvalidStateError");
      if (state.baseLayer && state.baseLayer._session !== this) {
        throw new DOMException("the layer belongs to another session", "InvalidStateError");
      }
      this._pending = { ...(this._pending || this.renderState), ...state };
    }
    requestAnimationFrame(callback) {
      if (this._ended) return 0;
      const handle = this._next++;
      this._callbacks.push({ handle, callback });
      return handle;
    }
    cancelAnimationFrame(handle) {
      this._callbacks = this._callbacks.filter((c) => c.handle !== handle);
    }
    end() {
      if (this._ended) return Promise.reject(new DOMException("session ended", "InvalidStateError"));
      this._shutdown();
      return Promise.resolve();
    }
    _shutdown() {
      this._ended = true;
      clearTimeout(this._timer);
      this._callbacks = [];
      if (device.session === this) device.session = null;
      const ev = new Event("end");
      ev.session = this;
      this.dispatchEvent(ev);
      if (typeof this.onend === "function") this.onend(ev);
    }
    _frame() {
      if (this._ended) return;
      this._timer = setTimeout(() => this._frame(), FRAME_MS);
      if (this._pending) { this.renderState = Object.freeze(this._pending); this._pending = null; }
      // A session without a layer has nowhere to draw: the spec runs no callbacks then.
      const layer = this.renderState.baseLayer;
      if (!layer || this._callbacks.length === 0) return;
      const callbacks = this._callbacks;
      this._callbacks = [];
      const frame = new Frame(this);
      const now = performance.now();
      for (const { callback } of callbacks) {
        try { callback(now, frame); } catch (e) { setTimeout(() => { throw e; }); }
      }
      frame._active = false;
      device.frames += 1;
      if (device.captures.length) {
        const waiting = device.captures;
        device.captures = [];
        const shot = layer._read();
        for (const resolve of waiting) resolve(shot);
      }
    }
  }

  const NativeLayer = window.XRWebGLLayer;
  // Chromium has its own XRWebGLLayer, which takes only its own sessions: a layer of an
  // emulated session is emulated, any other is the browser's.
  function XRWebGLLayer(session, gl, init = {}) {
    if (!(session instanceof Session)) {
      if (!NativeLayer) throw new TypeError("no WebXR in this browser");
      return new NativeLayer(session, gl, init);
    }
    if (session._ended) throw new DOMException("session ended", "InvalidStateError");
    const canvas = gl.canvas;
    canvas.width = 2 * EYE_WIDTH;
    canvas.height = EYE_HEIGHT;
    const layer = Object.create(XRWebGLLayer.prototype);
    const fields = {
      _session: session,
      context: gl,
      antialias: init.antialias ?? true,
      ignoreDepthValues: true,
      fixedFoveation: null,
      framebuffer: null,
      framebufferWidth: gl.drawingBufferWidth,
      framebufferHeight: gl.drawingBufferHeight,
    };
    for (const [name, value] of Object.entries(fields)) {
      Object.defineProperty(layer, name, { value, enumerable: !name.startsWith("_") });
    }
    return layer;
  }
  XRWebGLLayer.prototype.getViewport = function (view) {
    const width = this.framebufferWidth / 2;
    return { x: view.eye === "right" ? width : 0, y: 0, width, height: this.framebufferHeight };
  };
  // The whole framebuffer, bottom row first, as WebGL reads it.
  XRWebGLLayer.prototype._read = function () {
    const gl = this.context;
    const bound = gl.getParameter(gl.FRAMEBUFFER_BINDING);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    const { framebufferWidth: width, framebufferHeight: height } = this;
    const pixels = new Uint8Array(width * height * 4);
    gl.readPixels(0, 0, width, height, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
    gl.bindFramebuffer(gl.FRAMEBUFFER, bound);
    return { width, height, pixels };
  };
  XRWebGLLayer.getNativeFramebufferScaleFactor = () => 1;
  window.XRWebGLLayer = XRWebGLLayer;
  if (!window.XRSession) window.XRSession = Session;
  if (!window.XRRigidTransform) window.XRRigidTransform = RigidTransform;

  // Without a device Chromium never settles makeXRCompatible; with one it would resolve.
  for (const Context of [window.WebGLRenderingContext, window.WebGL2RenderingContext]) {
    if (Context) Context.prototype.makeXRCompatible = function () { return Promise.resolve(); };
  }

  class System extends EventTarget {
    isSessionSupported(mode) {
      return Promise.resolve(mode === "immersive-vr" || mode === "inline");
    }
    requestSession(mode, options = {}) {
      if (mode !== "immersive-vr") {
        return Promise.reject(new DOMException(`${mode} sessions are not emulated`, "NotSupportedError"));
      }
      // Browsers start an immersive session only from a user's gesture.
      if (navigator.userActivation && !navigator.userActivation.isActive) {
        return Promise.reject(new DOMException("an immersive session needs a user gesture", "SecurityError"));
      }
      if (device.session) {
        return Promise.reject(new DOMException("an immersive session is already running", "InvalidStateError"));
      }
      const required = options.requiredFeatures || [];
      const known = ["viewer", "local", "local-floor"];
      const missing = required.find((f) => !known.includes(f));
      if (missing) return Promise.reject(new DOMException(`${missing} is not emulated`, "NotSupportedError"));
      device.session = new Session(mode);
      return Promise.resolve(device.session);
    }
  }
  const system = new System();
  Object.defineProperty(Navigator.prototype, "xr", { configurable: true, get: () => system });

  const toPoint = (a, w) => (Array.isArray(a) ? { x: a[0], y: a[1], z: a[2], w: a[3] ?? w } : a);
  window.__xr = {
    // Where the controller is in the tracking origin's frame (WebXR: x right, y up, z back),
    // and whether its trigger and squeeze are held.
    setGrip({ position, orientation = [0, 0, 0, 1] }, trigger = false, squeeze = false) {
      device.grip = new RigidTransform(toPoint(position), toPoint(orientation));
      device.buttons = [!!trigger, !!squeeze];
    },
    // Whether the headset sees the controller (a lost one has no pose, its buttons unread).
    setTracked(tracked) { device.tracked = !!tracked; },
    // The wearer ends the session, from the headset's own menu.
    end() { if (device.session) device.session._shutdown(); },
    get running() { return device.session !== null; },
    get frames() { return device.frames; },
    // The framebuffer as the next frame left it.
    capture() {
      if (!device.session) return Promise.reject(new Error("no session"));
      return new Promise((resolve) => device.captures.push(resolve));
    },
    eye: { width: EYE_WIDTH, height: EYE_HEIGHT },
  };
})();
