#!/usr/bin/env bash
# compare.sh A B : compare two fingerprints (SHA256SUMS files, or the fingerprint directories).
# Prints OK (exit 0) or every differing / missing entry (exit 1). For a Parquet file whose raw
# bytes differ while its table content (_norm/<file>.table.csv) is equal, the line says
# "metadata/encoding only" (the .schema.txt line tells whether the dtypes changed).
set -uo pipefail
if [[ $# -ne 2 ]]; then
    echo "usage: $0 A/SHA256SUMS B/SHA256SUMS   (or the two fingerprint directories)" >&2
    exit 2
fi
A="$1"; B="$2"
[[ -d "$A" ]] && A="$A/SHA256SUMS"
[[ -d "$B" ]] && B="$B/SHA256SUMS"
for f in "$A" "$B"; do [[ -f "$f" ]] || { echo "compare: no such file: $f" >&2; exit 2; }; done
for f in "$A" "$B"; do
    failed="$(dirname "$f")/FAILED"
    [[ -f "$failed" ]] && { echo "compare: $(dirname "$f") is incomplete, its steps failed: $(tr '\n' ' ' < "$failed")" >&2; exit 2; }
done

awk '
    FNR == 1 { side++ }
    {
        h = $1; p = substr($0, index($0, "  ") + 2)
        if (side == 1) a[p] = h; else b[p] = h
        all[p] = 1
    }
    END {
        n = 0
        for (p in all) {
            if (!(p in a))      { out[++n] = "only in B:  " p }
            else if (!(p in b)) { out[++n] = "only in A:  " p }
            else if (a[p] != b[p]) {
                note = ""
                if (p ~ /\.parquet$/) {
                    t = "_norm/" p ".table.csv"
                    if ((t in a) && (t in b) && a[t] == b[t]) note = "   (raw bytes only: table content equal -> metadata/encoding only)"
                    else note = "   (table content differs too)"
                }
                out[++n] = "differs:    " p note
            }
        }
        if (n == 0) { print "OK"; exit 0 }
        # sort the report (portable: simple insertion sort)
        for (i = 2; i <= n; i++) { v = out[i]; j = i - 1; while (j > 0 && out[j] > v) { out[j + 1] = out[j]; j-- } out[j + 1] = v }
        for (i = 1; i <= n; i++) print out[i]
        printf "%d difference(s)\n", n
        exit 1
    }
' "$A" "$B"
