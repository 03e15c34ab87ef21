#!/usr/bin/env bash
# BC's seeds one after another (every core to each, how `watchlearn run` trained them before)
# against side by side (one child process per seed sharing the cores, how `watchlearn run`
# trains them on a CPU now: commands/side_by_side.rs), in one run on the same data: 30 pouring
# demonstrations by the simulated person at 64², both cameras, recorded frames and actions, the
# quick profile's [bc] (colour jitter 0.3) with EPOCHS epochs. Prints both wall times and the
# ratio. Usage: bench/bc_seeds_side_by_side.sh [EPOCHS=2] [SEEDS="0 1 2"] [THREADS=2]
set -euo pipefail
epochs="${1:-2}"
seeds="${2:-0 1 2}"
threads="${3:-2}"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="$root/target/release/watchlearn"
[ -x "$bin" ] || { echo "build first: cargo build --release -p watchlearn" >&2; exit 1; }
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$bin" -q --threads "$threads" demos record --task pour --episodes 30 --size 64 --out "$work/demos"
printf '[bc]\nepochs = %s\ncolour_jitter = 0.3\n' "$epochs" > "$work/bc.toml"
n=$(echo $seeds | wc -w)
each=$(( threads / n )); [ "$each" -ge 1 ] || each=1
train() {  # seed threads out
  "$bin" -q --device cpu --threads "$2" --seed "$1" --config "$work/bc.toml" \
    bc train --demos "$work/demos" --out "$3" --images rgb > /dev/null
}
start=$(date +%s.%N)
for s in $seeds; do train "$s" "$threads" "$work/one-after-another-$s"; done
mid=$(date +%s.%N)
for s in $seeds; do train "$s" "$each" "$work/side-by-side-$s" & done
wait
end=$(date +%s.%N)
awk -v a="$start" -v b="$mid" -v c="$end" -v n="$n" -v t="$threads" -v e="$each" -v ep="$epochs" 'BEGIN {
  printf "BC seeds (%d), %d epochs each, %d threads in all\n", n, ep, t
  printf "| how | wall s | speed-up |\n|---|---|---|\n"
  printf "| one after another, %d threads each (baseline) | %.1f | 1.00 |\n", t, b - a
  printf "| side by side, %d thread(s) each | %.1f | %.2f |\n", e, c - b, (b - a) / (c - b) }'
