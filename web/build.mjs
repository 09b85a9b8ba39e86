// Copies the vendored viewer into the package's static folder (run: cd web && npm ci && npm run build).
import { copyFileSync, mkdirSync } from "node:fs";

mkdirSync("../services/web/static/vendor", { recursive: true });
copyFileSync("node_modules/@google/model-viewer/dist/model-viewer.min.js",
             "../services/web/static/vendor/model-viewer.min.js");
