// Renders Foxglove Studio's App with one layout (GET layout.json) preselected and the recording named
// in this page's own URL (?ds=remote-file&ds.url=...&layoutId=...&time=..., Studio's deep-link
// parameters), then POSTs a snapshot of what each panel shows to /report every 500 ms:
// {ready, migrated, errors, tiles: [{id, title, text}], body}. No assertion here:
// the Python test decides.
(function () {
  "use strict";
  const errors = [];
  const show = (a) => {
    if (a && a.stack) return a.stack;
    if (a && typeof a === "object") {
      try { return JSON.stringify(a, (_k, v) => (v instanceof Error ? v.message : v)); } catch (_e) { /* cyclic */ }
    }
    return String(a);
  };
  for (const level of ["error", "warn"]) {
    const orig = console[level].bind(console);
    console[level] = (...args) => {
      errors.push(level + ": " + args.map(show).join(" ").slice(0, 2000));
      orig(...args);
    };
  }
  self.addEventListener("error", (e) => errors.push("uncaught: " + e.message));
  self.addEventListener("unhandledrejection", (e) => errors.push("unhandled rejection: " + ((e.reason && e.reason.stack) || e.reason)));

  const params = new URLSearchParams(location.search);
  const layoutId = params.get("layoutId") || "uav_prognosis";
  const state = { ready: false, migrated: null, errors, tiles: [], body: "" };

  // In-memory app settings: no telemetry, no sign-in prompt, no "open a file" dialog, no update check.
  const settings = new Map([
    ["telemetry.telemetryEnabled", false], ["telemetry.crashReportingEnabled", false],
    ["hideSignInPrompt", true], ["ui.open-dialog-startup", false], ["updates.enabled", false],
    ["launchPreference", "web"], ["timezone", "UTC"],
  ]);
  const appConfiguration = {
    get: (k) => settings.get(k),
    set: async (k, v) => { settings.set(k, v); },
    addChangeListener() {}, removeChangeListener() {},
  };

  // Layout storage holding the layout under test, imported the way Studio imports a stored layout
  // (migrateLayout: old fields to baseline/working, panel-state migrations).
  function layoutStorage(layout) {
    const byId = new Map([[layout.id, layout]]);
    return {
      list: async () => [...byId.values()],
      get: async (_ns, id) => byId.get(id),
      put: async (_ns, l) => { byId.set(l.id, l); return l; },
      delete: async (_ns, id) => { byId.delete(id); },
      importLayouts: async () => {},
      migrateUnnamespacedLayouts: async () => {},
    };
  }

  function snapshot() {
    // one entry per panel: Studio's panel root is [data-testid="panel-mouseenter-container <panel id>"]
    const prefix = "panel-mouseenter-container ";
    const tiles = [...document.querySelectorAll(`[data-testid^="${prefix}"]`)].map((el) => ({
      id: el.getAttribute("data-testid").slice(prefix.length),
      title: (el.querySelector("[data-testid='mosaic-drag-handle']") || {}).innerText || "",
      text: el.innerText,
    }));
    state.tiles = tiles;
    state.body = document.body.innerText.slice(0, 20000);
    fetch("report", { method: "POST", body: JSON.stringify(state) }).catch(() => {});
  }

  async function main() {
    const text = await (await fetch("layout.json")).text();
    let layout;
    try {
      layout = self.migrateLayout({ id: layoutId, name: "uav_prognosis under test", data: JSON.parse(text) });
      state.migrated = layout.baseline.data;
    } catch (e) {
      errors.push("migrateLayout: " + ((e && e.stack) || e));
      state.migrated = null;
      snapshot();
      return;
    }
    // the last selected layout, as Studio's user profile (localStorage) would remember it
    localStorage.setItem("studio.profile-data", JSON.stringify({ currentLayoutId: layoutId }));
    await self.initI18n();
    const app = React.createElement(self.App, {
      deepLinks: [location.href],
      dataSources: [new self.RemoteDataSourceFactory(), new self.McapLocalDataSourceFactory()],
      appConfiguration,
      layoutStorage: layoutStorage(layout),
      extensionLoaders: [],
      enableGlobalCss: true,
    });
    ReactDOM.render(app, document.getElementById("root"));
    state.ready = true;
    setInterval(snapshot, 500);
  }
  main().catch((e) => { errors.push("harness: " + ((e && e.stack) || e)); snapshot(); });
})();
