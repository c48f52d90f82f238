"""The samples-per-pixel convergence report (``report = "spp_convergence"``)."""

from __future__ import annotations

from mirrorbench.bench import plots
from mirrorbench.bench.analysis import spp_convergence
from mirrorbench.bench.markdown import fmt, md_table, setup_lines
from mirrorbench.errors import InputError


def write(info, frames, poses, dets, pts, out):
    ref = info["experiment"]["analysis"]["reference_spp"]
    x = "render.spp"
    if x not in pts.columns:
        raise InputError("an spp_convergence report needs a sweep over render.spp")
    present = sorted(set(pts[x]))
    ref_note = ""
    if ref not in present:
        ref_note = (f"(The configured {ref}-spp reference was not rendered in this run -- `--quick`? -- so the "
                    f"highest rendered spp, {present[-1]:g}, is the reference.)")
        ref = present[-1]
    tab, conv = spp_convergence(frames, pts, ref, x)
    tab.to_csv(out / "spp_convergence.csv", index=False, float_format="%.4g")
    others = [c for c in pts.columns if c.count(".") and c != x]
    L = ["# Samples-per-pixel convergence", "", "## Setup", ""] + setup_lines(info) + [""]
    L += [f"Each spp is compared with the {ref}-spp reference at the same point and detector: the detection "
          "rates' 95 % Wilson intervals must overlap, and so must the 95 % t-intervals of the mean corner RMSE "
          "of correct detections. The converged spp is the lowest from which every higher spp also matches.", ""]
    if tab.empty:
        L += ["**No result: the reference detects nothing at any point, so the comparison is uninformative.**", ""]
    else:
        L += [f"**Result: the lowest converged spp is {conv}** (points where the reference detects nothing are "
              "left out)." if conv is not None else "**No spp below the reference matches it everywhere.**", ""]
    if ref_note:
        L += [ref_note, ""]
    if not tab.empty:
        L += [md_table(list(tab.columns), [[fmt(v, 3) if isinstance(v, float) else v for v in r]
                                            for r in tab.itertuples(index=False)]), ""]
    groups = pts.groupby(others, sort=True) if others else [((), pts)]
    for kv, g in groups:
        kv = kv if isinstance(kv, tuple) else (kv,)
        tag = "_".join(f"{c.split('.')[-1]}{v:g}" for c, v in zip(others, kv))
        label = ", ".join(f"{c} = {v:g}" for c, v in zip(others, kv))
        f = f"spp_rate{'_' + tag if tag else ''}.png"
        plots.rate_vs(g, x, "samples per pixel", out / f, ylim=(-0.03, 1.03), xlog=True,
                      title=f"Detection rate vs spp{' (' + label + ')' if label else ''}")
        L += [f"![rate vs spp {label}]({f})", ""]
    return "\n".join(L)


