// Copies the vendored viewer into the package's static folder (run: cd web && npm ci && npm run build).
import { copyFileSync, mkdirSync } from "node:fs";

mkdirSync("../services/web/static/vendor", { recursive: true });
copyFileSync("node_modules/@google/model-viewer/dist/model-viewer.min.js",
             "../services/web/static/vendor/model-viewer.min.js");

// axe-core for the page's accessibility test (tests/service/browser.py injects it): a test tool, not shipped.
mkdirSync("../tests/service/web", { recursive: true });
copyFileSync("node_modules/axe-core/axe.min.js", "../tests/service/web/axe.min.js");
