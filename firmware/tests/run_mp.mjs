// The firmware's tests on the real MicroPython VM (MicroPython 1.27 compiled to WebAssembly,
// npm @micropython/micropython-webassembly-pyscript, pinned in firmware/package-lock.json).
//
//   node firmware/tests/run_mp.mjs [--modules DIR] [--vectors FILE] [--exec CODE]
//
// Copies firmware/airpulse_fw, firmware/tests (+ fakes) and the protocol vectors into the VM's
// file system and runs tests/run.py's main() (or CODE). Exit status 0 only when every test passed.
import fs from "fs";
import path from "path";
import { fileURLToPath, pathToFileURL } from "url";

const here = path.dirname(fileURLToPath(import.meta.url));
const fwdir = path.resolve(here, "..");
const args = process.argv.slice(2);
const opt = (name, dflt) => { const i = args.indexOf(name); return i >= 0 ? args[i + 1] : dflt; };
const modules = opt("--modules", process.env.AIRPULSE_NODE_MODULES || path.join(fwdir, "node_modules"));
const vectors = opt("--vectors", path.resolve(fwdir, "..", "docs", "protocol-vectors.json"));
const code = opt("--exec", null);

const pkg = path.join(modules, "@micropython", "micropython-webassembly-pyscript", "micropython.mjs");
if (!fs.existsSync(pkg)) {
  console.error(`run_mp: MicroPython VM not found at ${pkg} (run scripts/setup.sh)`);
  process.exit(2);
}
// one clear line on any failure (an uncaught error would print the minified VM source)
process.on("uncaughtException", (e) => { console.error(`run_mp: ${e.name || "Error"}: ${e.message}`); process.exit(1); });
const { loadMicroPython } = await import(pathToFileURL(pkg).href);
const mp = await loadMicroPython({
  heapsize: 16 * 1024 * 1024,
  stdout: (l) => process.stdout.write(l + "\n"),
  stderr: (l) => process.stderr.write(l + "\n"),
});

// the process's CPU time [us] for benchmarks (a loaded machine stretches wall-clock ticks, not this)
mp.registerJsModule("jscpu", { cpu_us: () => { const u = process.cpuUsage(); return u.user + u.system; } });

function copyTree(src, dst) {
  try { mp.FS.mkdir(dst); } catch (e) { /* exists */ }
  for (const name of fs.readdirSync(src)) {
    const s = path.join(src, name), d = dst + "/" + name;
    if (fs.statSync(s).isDirectory()) { if (name !== "__pycache__" && name !== "node_modules") copyTree(s, d); }
    else if (name.endsWith(".py") || name.endsWith(".json")) mp.FS.writeFile(d, fs.readFileSync(s));
  }
}
mp.FS.mkdir("/fw");
copyTree(path.join(fwdir, "airpulse_fw"), "/fw/airpulse_fw");
copyTree(path.join(fwdir, "tests"), "/fw/tests");
mp.FS.writeFile("/fw/vectors.json", fs.readFileSync(vectors));

try {
  mp.runPython("import sys\nsys.path.insert(0, '/fw')\nsys.path.insert(0, '/fw/tests/fakes')\n"
               + "sys.path.insert(0, '/fw/tests')\n");
  if (code !== null) {
    mp.runPython(code);
  } else {
    mp.runPython("import run\n_failed = run.main('/fw/vectors.json')\n");
    const failed = mp.globals.get("_failed");
    process.exit(failed === 0 ? 0 : 1);
  }
} catch (e) {
  console.error(e.name === "PythonError" ? e.message : `run_mp: ${e.name}: ${e.message}`);
  process.exit(1);
}
