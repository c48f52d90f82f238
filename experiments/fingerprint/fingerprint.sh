#!/usr/bin/env bash
# Output fingerprint of a mirrorbench checkout: tiny renders through every image path, one
# simulated landing, a deterministic R-PnP probe; then OUTDIR/SHA256SUMS (see fp_normalise.py).
#
#   fingerprint.sh REPO OUTDIR        e.g. fingerprint.sh ../base-checkout /tmp/fp-base
#   compare.sh OUTDIR_A/SHA256SUMS OUTDIR_B/SHA256SUMS
#
# Env: FP_PYTHON (default: this project's .venv/bin/python), FP_SKIP_FLY=1 (skip the ~90 s flight),
#      FP_MASK=broad (also mask every *time* / *_s key in JSON/TOML, see fp_normalise.py).
# Exit status: 0 when every step ran (the fly exit code itself is part of the fingerprint, in
# logs/fly.log), 1 when a step failed (its log says why; the SUMS are still written).
set -uo pipefail

if [[ $# -ne 2 ]]; then
    echo "usage: $0 REPO OUTDIR" >&2
    exit 2
fi
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO="$(cd "$1" && pwd)" || { echo "fingerprint: no such checkout: $1" >&2; exit 2; }
OUT="$2"
PY="${FP_PYTHON:-$HERE/../../.venv/bin/python}"
PY="$(cd "$(dirname "$PY")" && pwd)/$(basename "$PY")"   # absolute, but not through the venv's symlink

# OUTDIR: created fresh; an earlier fingerprint there (marker file) is replaced, anything else refused.
if [[ -e "$OUT" ]]; then
    if [[ -f "$OUT/.fingerprint" ]]; then
        rm -rf -- "$OUT"
    elif [[ -n "$(ls -A "$OUT" 2>/dev/null)" ]]; then
        echo "fingerprint: $OUT exists and is not an earlier fingerprint; refusing to overwrite" >&2
        exit 2
    fi
fi
mkdir -p "$OUT" && OUT="$(cd "$OUT" && pwd)"
touch "$OUT/.fingerprint"
mkdir -p "$OUT/_meta" "$OUT/logs"

# A deterministic, checkout-pinned environment.
export PYTHONPATH="$REPO"
export PYTHONDONTWRITEBYTECODE=1     # never write __pycache__ into the checkout under test
export PYTHONHASHSEED=0
export TZ=UTC LC_ALL=C.UTF-8 LANG=C.UTF-8
export MPLBACKEND=Agg
unset MIRRORBENCH_VARIANT 2>/dev/null || true   # the checkout's own variant choice (recorded below)
cd "$OUT"   # nothing relative to the caller's directory

T0=$(date +%s)
FAILED=()

# The checkout under test must win over the venv's editable install.
RESOLVED="$("$PY" -c 'import mirrorbench, os; print(os.path.realpath(mirrorbench.__file__))')"
case "$RESOLVED" in
    "$(realpath "$REPO")"/*) ;;
    *) echo "fingerprint: mirrorbench resolves to $RESOLVED, not under $REPO" >&2; exit 2 ;;
esac
{
    echo "repo $REPO"
    echo "commit $(git -C "$REPO" rev-parse HEAD 2>/dev/null || echo '?')"
    echo "dirty $(git --no-optional-locks -C "$REPO" status --porcelain 2>/dev/null | wc -l)"
    echo "mirrorbench $RESOLVED"
    echo "python $PY"
    "$PY" -c 'from mirrorbench.render.variant import variant_info as v; i = v(); print("variant", i["variant"]); print("libllvm", i["libllvm"])' 2>&1
    echo "started $(date -u +%FT%TZ)"
} > "$OUT/_meta/info.txt"

MB=("$PY" -m mirrorbench.cli)
S="$REPO/scenes"
# the mount's tilt-down field (renamed from pitch_deg): whichever the checkout under test knows
MOUNT_TILT=pitch_deg; grep -q "tilt_down_deg" "$REPO/mirrorbench/config/scene.py" && MOUNT_TILT=tilt_down_deg
TINY=(--frames 2 --spp 4 --set camera.scale=0.25 --no-progress)   # 240x180, 4 spp (= 4^k: thread-count independent)

step() {  # step NAME CMD...   (log: logs/NAME.log, with the command and its exit code)
    local name="$1"; shift
    local t=$(date +%s)
    {
        printf 'cmd:'; printf ' %q' "$@"; printf '\n'   # (masked in the hashed copy: paths vary)
        "$@"
        echo "rc=$?"
    } > "$OUT/logs/$name.log" 2>&1
    local rc; rc=$(tail -n 1 "$OUT/logs/$name.log" | sed -n 's/^rc=//p')
    echo "$name rc=$rc $(( $(date +%s) - t )) s" | tee -a "$OUT/_meta/timing.txt"
    [[ "$rc" == 0 ]] || FAILED+=("$name (rc=$rc)")
}

# 1. Datasets through every image path.
# 1a. clean indoor room (the Table 1 scene as shipped: PNG, clean sRGB encoding)
step render_indoor "${MB[@]}" render "$S/table1_indoor.toml" --out "$OUT/render/indoor" "${TINY[@]}"
# 1b. open floor (ambient + 2 panels, roughplastic floor) with linear EXR output
step render_open_exr "${MB[@]}" render "$S/table1_open.toml" --out "$OUT/render/open_exr" "${TINY[@]}" --exr
# 1c. outdoor (sun + sky, grass), clean path; lighting.scale keeps it off the saturation (as realism.toml does)
step render_outdoor "${MB[@]}" render "$S/outdoor.toml" --out "$OUT/render/outdoor" "${TINY[@]}" \
    --set lighting.scale=0.0033 --seed 1
# 1d. realistic: sensor/ISP (auto exposure, shot + read noise, ADC) + H.264 link + vibration motion blur,
#     3 frames (AE lag, a P frame), tripod jitter
step render_realistic "${MB[@]}" render "$S/table1_indoor.toml" --out "$OUT/render/realistic" \
    --frames 3 --spp 4 --set camera.scale=0.25 --no-progress --seed 2 \
    --set sensor.enabled=true --set video.codec=h264 --set sensor.blur.enabled=true \
    --set sensor.blur.vibration_deg=0.0071 --set sensor.blur.vibration_m=0.0000062 \
    --set motion.jitter_position_m=0.001 --set motion.jitter_angle_deg=0.05
# 1e. non-default camera mount pitch and mirror tilt (and distance, edge height), jittered poses
step render_mount_mirror "${MB[@]}" render "$S/table1_indoor.toml" --out "$OUT/render/mount_mirror" \
    "${TINY[@]}" --seed 3 --set "mount.$MOUNT_TILT=14.0" --set mirror.tilt_deg=33.5 \
    --set mirror.edge_height_m=0.002 --set rig.distance_m=2.6 \
    --set motion.jitter_position_m=0.002 --set motion.jitter_angle_deg=0.1
# 1f. the other sensor switches: outdoor through the sensor (auto exposure on sunlight) with the Bayer
#     mosaic + demosaic, cos4 vignetting and the JPEG link
step render_outdoor_sensor "${MB[@]}" render "$S/outdoor.toml" --out "$OUT/render/outdoor_sensor" \
    "${TINY[@]}" --seed 4 --set sensor.enabled=true --set sensor.bayer=true --set sensor.vignetting=cos4 \
    --set video.codec=jpeg
# 1g. a glass (second-surface) mirror, Mitsuba's path tracer instead of the NEE integrator, a pinhole,
#     and rolling-shutter motion blur from a moving, turning drone (no sensor: the clean encoding)
#     (rolling shutter under the outdoor auto exposure would need thousands of sub-frames: not here)
step render_glass_path "${MB[@]}" render "$S/table1_indoor.toml" --out "$OUT/render/glass_path" \
    "${TINY[@]}" --seed 5 --set mirror.surface=glass --set render.integrator=path \
    --set camera.aperture_radius_m=0.0 --set sensor.blur.enabled=true --set sensor.blur.rolling_shutter=true \
    --set "sensor.blur.velocity_mps=[0.3, 0.1, 0.0]" --set "sensor.blur.angular_rate_dps=[0.0, 5.0, 2.0]"

# 2. One simulated landing, the rendered camera in the loop (480x360, 4 spp, sensor + H.264).
if [[ "${FP_SKIP_FLY:-0}" != 1 ]]; then
    step fly "${MB[@]}" fly --sim --quick --seed 11 --out "$OUT/fly" --no-progress
fi

# 3. R-PnP and the pose API on a seeded set of synthetic problems.
step rpnp "$PY" "$HERE/rpnp_probe.py" "$OUT/rpnp"

# 4. Hashes (raw + normalised).
echo "finished $(date -u +%FT%TZ) ($(( $(date +%s) - T0 )) s)" >> "$OUT/_meta/info.txt"
"$PY" "$HERE/fp_normalise.py" "$OUT" "$REPO" > "$OUT/_meta/normalise.log" 2>&1 \
    || { cat "$OUT/_meta/normalise.log" >&2; FAILED+=("normalise"); }
echo "fingerprint: $(wc -l < "$OUT/SHA256SUMS") entries in $OUT/SHA256SUMS, $(( $(date +%s) - T0 )) s"
if (( ${#FAILED[@]} )); then
    printf '%s\n' "${FAILED[@]}" > "$OUT/FAILED"   # compare.sh refuses an incomplete fingerprint
    printf 'fingerprint: FAILED step: %s\n' "${FAILED[@]}" >&2
    exit 1
fi
exit 0
