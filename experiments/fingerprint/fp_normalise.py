#!/usr/bin/env python
"""Hash every file a fingerprint run produced; normalise the ones that legitimately vary.

Usage: python fp_normalise.py OUTDIR REPO

Writes
  OUTDIR/_norm/...        normalised copies (JSON / TOML / logs) and Parquet table dumps
  OUTDIR/_norm/NORMALISED.txt   every value that was masked (file: key path), for review
  OUTDIR/RAW_SHA256SUMS   sha256 of every produced file as written (informational only)
  OUTDIR/SHA256SUMS       what compare.sh compares: raw hash for byte-stable files, the
                          normalised copy's hash for text files with hashes/timings/paths,
                          and for each Parquet file both the raw bytes and the table content.
Both SUMS files are `sha256sum -c` compatible from OUTDIR.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import sys
from pathlib import Path

import numpy as np

# ----------------------------------------------------------------------------- masking rules
# Keys whose values legitimately change with the code or the clock, not with the outputs.
#  - code / config hashes and content digests (the content itself is hashed separately)
#  - wall-clock timings, CPU times, throughput, timestamps, hosts
# NOT masked: simulated-time keys of the flight (t_s, duration_s, sim_time_s, phase_times_s,
# latency_s, ...) -- they are deterministic outputs of the simulation; masking every *_s / *time*
# key would hide real regressions. FP_MASK=broad masks those too (the literal brief).
SHA_TOKENS = {"sha", "sha1", "sha224", "sha256", "sha384", "sha512", "md5", "digest", "checksum"}
STAMP_TOKENS = {"timestamp", "date", "datetime", "created", "started", "finished", "hostname", "host",
                "pid", "machine"}
CLOCK_TOKENS = {"wall", "walltime", "cpu", "elapsed", "runtime", "uptime", "perf", "timing", "timings"}
# A clock token counts only as a duration: the key is the token itself or ends in a time unit /
# "total" / "sim" (wall_s, cpu_s, elapsed_s, wall_per_sim); wall_reflectance is a scene value.
CLOCK_ENDS = {"s", "ms", "us", "ns", "sec", "secs", "seconds", "min", "time", "total", "sim"}
BROAD_KEY = re.compile(r"(time|_s$|_s_|elapsed)", re.I)
BROAD = os.environ.get("FP_MASK", "").lower() == "broad"


def _tokens(key: str) -> list[str]:
    return [t for t in re.split(r"[_\-. /]+", key.lower()) if t]


def masked_key(key: str) -> bool:
    """Hash keys (``config_hash``, ``hashes``, ``image_sha256``), stamps (``timestamp``, ``date``,
    ``host``) and wall-clock durations (``wall_s``, ``cpu_s``, ``render_s_total``, ``wall_per_sim``)."""
    toks = _tokens(key)
    if not toks:
        return False
    if any("hash" in t for t in toks) or any(t in SHA_TOKENS for t in toks):
        return True
    if any(t in STAMP_TOKENS for t in toks):
        return True
    if any(t in CLOCK_TOKENS for t in toks) and (len(toks) == 1 or toks[-1] in CLOCK_ENDS):
        return True
    if toks[:2] == ["render", "s"]:  # render_s, render_s_total: wall-clock render time
        return True
    return bool(BROAD and BROAD_KEY.search(key))


# Parquet columns that are wall-clock measurements (dropped from the table dump; the raw file hash
# is then left out of SHA256SUMS for that file). Filled from what the determinism check showed.
PARQUET_VOLATILE = {
    # "flight/flight.parquet": ["wall_s"],
}

TEXT_NORMALISE = (".json", ".toml", ".log")
MASK = "X"


class Paths:
    """Replace the checkout's and the output directory's absolute paths with placeholders."""

    def __init__(self, repo: Path, out: Path):
        pairs = []
        # the interpreter's environment (a checkout's .venv, or the one borrowed for an old checkout)
        venv = Path(sys.prefix)
        for p, tag in ((venv, "<VENV>"), (repo, "<REPO>"), (out, "<OUT>")):
            for v in {str(p), os.path.realpath(p)}:
                pairs.append((v.rstrip("/"), tag))
        self.pairs = sorted(pairs, key=lambda kv: -len(kv[0]))

    def __call__(self, s: str) -> str:
        for v, tag in self.pairs:
            s = s.replace(v, tag)
        return s


def norm_json(obj, paths, path="", hits=None):
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            kp = f"{path}.{k}" if path else str(k)
            if masked_key(str(k)) and not isinstance(v, (dict, list)):
                out[k] = MASK
                hits.append(kp)
            elif masked_key(str(k)):
                # e.g. "hashes": {"images": {...}} -- mask every leaf, keep the key structure
                out[k] = norm_json(_mask_leaves(v), paths, kp, hits)
                hits.append(kp + ".*")
            else:
                out[paths(str(k)) if isinstance(k, str) else k] = norm_json(v, paths, kp, hits)
        return out
    if isinstance(obj, list):
        return [norm_json(v, paths, f"{path}[{i}]", hits) for i, v in enumerate(obj)]
    if isinstance(obj, str):
        return paths(obj)
    return obj


def _mask_leaves(d):
    if isinstance(d, dict):
        return {k: _mask_leaves(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_mask_leaves(v) for v in d]
    return MASK


TOML_KV = re.compile(r"^(\s*)([A-Za-z0-9_\-\"'.]+)(\s*=\s*)(.*)$")


def norm_toml(text, paths, hits):
    out = []
    for i, line in enumerate(text.splitlines(keepends=True)):
        m = TOML_KV.match(line)
        if m and masked_key(m.group(2).strip("\"'")):
            line = f"{m.group(1)}{m.group(2)}{m.group(3)}\"{MASK}\"\n"
            hits.append(f"line {i + 1}: {m.group(2)}")
        out.append(paths(line))
    return "".join(out)


LOG_RULES = [
    (re.compile(r"\d+(\.\d+)?(\s*)(s|sec|seconds|min|ms)(\s+)wall"), r"X\2\3\4wall"),   # "84 s wall"
    (re.compile(r"wall(\s*[:=]?\s*)\d+(\.\d+)?"), r"wall\1X"),
    (re.compile(r"\d+(\.\d+)?\s*(it/s|s/it|frames?/s|fps)"), r"X \2"),
    (re.compile(r"\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}:\d{2}(\.\d+)?([+-]\d{2}:?\d{2}|Z)?"), "<DATETIME>"),
    (re.compile(r"(\.py):\d+:"), r"\1:N:"),  # warning locations move with a refactor
    (re.compile(r"\b[0-9a-f]{40,64}\b"), "<HEX>"),
]


def norm_log(text, paths, hits):
    # the command line names the interpreter and this tool's own folder, which differ by checkout
    text = "\n".join("cmd: <command>" if line.startswith("cmd:") else line for line in text.split("\n"))
    text = paths(text)
    for rx, rep in LOG_RULES:
        text, n = rx.subn(rep, text)
        if n:
            hits.append(f"{n} x /{rx.pattern}/")
    return text


# ----------------------------------------------------------------------------- parquet
def _cell(v):
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_cell(x) for x in v) + "]"
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (bytes, bytearray)):
        return v.hex()
    return repr(v) if not isinstance(v, str) else v


def parquet_dump(path: Path, drop):
    import pandas as pd
    import pyarrow.parquet as pq

    df = pd.read_parquet(path)
    df = df.drop(columns=[c for c in drop if c in df.columns])
    for c in df.columns:
        if df[c].dtype == object:
            df[c] = df[c].map(_cell)
    csv = df.to_csv(index=True, float_format=None, lineterminator="\n")
    schema = pq.read_schema(path)
    lines = [f"rows {len(df)}", f"dropped {sorted(drop)}"]
    lines += [f"{f.name}: {f.type}" for f in schema if f.name not in drop]
    lines += [f"pandas dtype {c}: {df[c].dtype}" for c in df.columns]
    return csv, "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- main
def sha(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


SKIP_TOP = {"_norm", "_meta", "SHA256SUMS", "RAW_SHA256SUMS", ".fingerprint"}


def main(out: Path, repo: Path) -> int:
    out, repo = out.resolve(), repo.resolve()
    paths = Paths(repo, out)
    norm_root = out / "_norm"
    norm_root.mkdir(exist_ok=True)
    files = sorted(p for p in out.rglob("*") if p.is_file()
                   and p.relative_to(out).parts[0] not in SKIP_TOP)
    raw, sums, report = [], [], []
    for p in files:
        rel = p.relative_to(out).as_posix()
        h = sha(p)
        raw.append(f"{h}  {rel}")
        suffix = p.suffix.lower()
        if suffix in TEXT_NORMALISE:
            hits: list[str] = []
            text = p.read_text(encoding="utf-8", errors="surrogateescape")
            if suffix == ".json":
                try:
                    obj = json.loads(text)
                    new = json.dumps(norm_json(obj, paths, "", hits), indent=1, ensure_ascii=False) + "\n"
                except json.JSONDecodeError:
                    new = norm_log(text, paths, hits)
            elif suffix == ".toml":
                new = norm_toml(text, paths, hits)
            else:
                new = norm_log(text, paths, hits)
            if new != text or hits:
                q = norm_root / rel
                q.parent.mkdir(parents=True, exist_ok=True)
                q.write_text(new, encoding="utf-8", errors="surrogateescape")
                sums.append(f"{sha(q)}  _norm/{rel}")
                report.append(f"{rel}: " + ("; ".join(hits) if hits else "paths only"))
            else:
                sums.append(f"{h}  {rel}")
        elif suffix == ".parquet":
            drop = PARQUET_VOLATILE.get(rel, [])
            if not drop:
                sums.append(f"{h}  {rel}")
            csv, schema = parquet_dump(p, drop)
            for ext, content in ((".table.csv", csv), (".schema.txt", schema)):
                q = norm_root / (rel + ext)
                q.parent.mkdir(parents=True, exist_ok=True)
                q.write_text(content, encoding="utf-8")
                sums.append(f"{sha(q)}  _norm/{rel}{ext}")
            report.append(f"{rel}: table content dumped (.table.csv, .schema.txt)"
                          + (f"; volatile columns dropped {drop}, raw bytes not compared" if drop else ""))
        else:
            sums.append(f"{h}  {rel}")
    (norm_root / "NORMALISED.txt").write_text("\n".join(report) + "\n")
    sums.append(f"{sha(norm_root / 'NORMALISED.txt')}  _norm/NORMALISED.txt")
    key = lambda line: line.split("  ", 1)[1]  # noqa: E731
    (out / "RAW_SHA256SUMS").write_text("\n".join(sorted(raw, key=key)) + "\n")
    (out / "SHA256SUMS").write_text("\n".join(sorted(sums, key=key)) + "\n")
    print(f"fp_normalise: {len(files)} files, {len(sums)} fingerprint lines, {len(report)} normalised/dumped")
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2])))
