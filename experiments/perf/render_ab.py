"""Interleaved A/B timing of renderer settings on the Table 1 scene (wall and process CPU time).

Usage: ``.venv/bin/python experiments/perf/render_ab.py NAME:KEY=VAL,... [NAME:...]`` (env: ``SCALE``
resolution factor, default 0.5; ``BLOCKS`` interleaved blocks of 3 frames, default 3). The first
variant is the baseline. Keys: ``rr`` (rr_depth, default 5 = Mitsuba's), ``md`` (max_depth, 4),
``floor`` (floor.roughness), ``sv=0`` (roughplastic without visible-normal sampling), ``it``
(undistortion iterations), ``mesh=1`` (floor as a 2-triangle PLY mesh), ``thr`` (Dr.Jit threads),
``flag_<JitFlag>=0|1``; env ``W8=avx2|keep`` sets the LLVM target to 8 lanes (AVX2 or AVX-512).
Example: ``BLOCKS=6 .venv/bin/python experiments/perf/render_ab.py rr5:rr=5 rr3:rr=3``.
A development tool: it drives ``Renderer`` internals (``_update``, ``_scene``) with explicit integrators.
"""
import sys, time, os
from pathlib import Path
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
import numpy as np
from mirrorbench.render.variant import choose_variant; choose_variant()
from mirrorbench.config.scene import load_scene
from mirrorbench.render.renderer import Renderer
sys.path.insert(0, str(ROOT / "experiments" / "perf"))
from render_speed import sweep_poses
scale = float(os.environ.get("SCALE", "0.5")); spp = 16
variants = sys.argv[1:]
import drjit as dr, mitsuba as mi
if os.environ.get("W8"):
    from render_ab_target import set_target
    if os.environ["W8"] == "avx2": set_target(b"haswell", b"+avx,+avx2,+fma,+f16c,+popcnt,+sse4.2", 8)
    else: set_target(None, None, 8)
base_scene = load_scene(str(ROOT / "scenes" / "table1_indoor.toml"), [f"camera.scale={scale}"])
poses = sweep_poses(base_scene, 3)
# variant spec: name:key=val,key=val ; keys: rr, md, floor(roughness), thr, flag_<Name>=0/1, iters
def quad_mesh(T, bsdf):
    import tempfile
    V = np.array([[-1, -1, 0, 1], [1, -1, 0, 1], [1, 1, 0, 1], [-1, 1, 0, 1]], float) @ T.T
    mesh = mi.Mesh("q", 4, 2, has_vertex_texcoords=True)
    prm = mi.traverse(mesh)
    prm["vertex_positions"] = type(prm["vertex_positions"])(np.ascontiguousarray(V[:, :3], np.float32).ravel())
    prm["faces"] = type(prm["faces"])(np.array([0, 1, 2, 0, 2, 3], np.uint32))
    prm["vertex_texcoords"] = type(prm["vertex_texcoords"])(np.array([0, 0, 1, 0, 1, 1, 0, 1], np.float32))
    prm.update()
    fd, path = tempfile.mkstemp(suffix=".ply"); os.close(fd)
    mesh.write_ply(path)
    sh = mi.load_dict({"type": "ply", "filename": path, "face_normals": True, "bsdf": bsdf})
    os.remove(path)
    return sh
runs = []
renderers = {}
for v in variants:
    name, _, kv = v.partition(":")
    opts = dict(x.split("=") for x in kv.split(",") if x)
    ov = [f"camera.scale={scale}"]
    if "floor" in opts: ov.append(f"floor.roughness={opts['floor']}")
    if "sv" in opts: ov.append("sv")
    if "mesh" in opts: ov.append("mesh")
    if "it" in opts: ov.append("it" + opts["it"])
    key = tuple(ov)
    if key not in renderers:
        import mirrorbench.render.scene_builder as sb
        orig = sb._floor
        if "mesh" in opts:
            def patched(scene, orig=orig):
                d = orig(scene)
                return quad_mesh(np.array(d["to_world"].matrix, dtype=float), d["bsdf"])
            sb._floor = patched
        if "sv" in opts:
            def patched(scene, orig=orig):
                d = orig(scene); d["bsdf"]["sample_visible"] = False; return d
            sb._floor = patched
        import mirrorbench.render.camera_plugin as sm
        osd = sm.sensor_dict
        if "it" in opts:
            sm.sensor_dict = lambda *a, _n=int(opts["it"]), **k: osd(*a, iterations=_n, **k)
        renderers[key] = Renderer(load_scene(str(ROOT / "scenes" / "table1_indoor.toml"), [o for o in ov if o not in ("sv", "mesh") and not o.startswith("it")]))
        sm.sensor_dict = osd
        sb._floor = orig
    r = renderers[key]
    integ = mi.load_dict({"type": "path", "max_depth": int(opts.get("md", 4)), "rr_depth": int(opts.get("rr", 5)),
                          "hide_emitters": opts.get("hide", "0") == "1"})
    runs.append((name, r, integ, opts))
def do(name, r, integ, opts, T, seed):
    flags = {k[5:]: v for k, v in opts.items() if k.startswith("flag_")}
    old = {}
    for f, val in flags.items():
        F = getattr(dr.JitFlag, f); old[F] = dr.flag(F); dr.set_flag(F, val == "1")
    if "thr" in opts: dr.set_thread_count(int(opts["thr"]))
    r._update(T, None, None, None)
    img = mi.render(r._scene, integrator=integ, spp=spp, seed=dr.opaque(mi.UInt32, seed))
    a = np.asarray(img)
    for F, val in old.items(): dr.set_flag(F, val)
    if "thr" in opts: dr.set_thread_count(os.cpu_count())
    return a
for run in runs:  # warm
    for T in poses: do(*run, T, 0)
tot = {run[0]: 0.0 for run in runs}
cpu = {run[0]: 0.0 for run in runs}
for b in range(int(os.environ.get("BLOCKS", "3"))):
    for run in runs:
        t0 = time.perf_counter(); c0 = time.process_time()
        for i, T in enumerate(poses): do(*run, T, b * 10 + i)
        tot[run[0]] += time.perf_counter() - t0; cpu[run[0]] += time.process_time() - c0
t_base = tot[runs[0][0]]
for n, t in tot.items():
    nsamp = len(poses) * int(os.environ.get("BLOCKS", "3")) * spp * round(960 * scale) * round(720 * scale)
    print(f"{n:20s} {t:7.2f}s  speedup vs {runs[0][0]}: {t_base / t:.3f} | CPU {cpu[n]:.2f}s, CPU-time speedup {cpu[runs[0][0]] / cpu[n]:.3f}, {1e9 * cpu[n] / nsamp:.0f} ns CPU/sample, CPU share {cpu[n] / t:.2f}")
print("threads default", dr.thread_count(), "load", os.getloadavg())
