#!/usr/bin/env bash
# Reproduce the three experiments of Banerjee et al., "Contingency Planning Using Bi-level MDPs for
# Space Missions" (IEEE Aerospace 2024) at the paper's settings (500 episodes per policy), plus the
# reference implementation's own bookkeeping, with the reference's instances (semantics.md section 6).
#
#     bench/reproduce_paper.sh [OUT]          # default OUT: out/paper (git-ignored)
#
# Everything lands under OUT; OUT/runtime.txt says how long it took and how loaded the machine was.
# docs/results.md reports one such run (copied with bench/publish_results.sh OUT).
# Re-running with the same OUT resumes: finished rows are kept (--resume), the figures are redrawn.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="${1:-$ROOT/out/paper}"
MDPDSL="${MDPDSL:-$ROOT/.venv/bin/mdpdsl}"
EX="$ROOT/examples"
SIMS="${SIMS:-500}"
SEED="${SEED:-0}"
mkdir -p "$OUT"/exp1 "$OUT"/exp2 "$OUT"/exp3

start=$(date +%s)
load_start=$(cut -d' ' -f1-3 /proc/loadavg)
step() { printf '\n== %s\n' "$*" >&2; }
run() { printf '$ mdpdsl %s\n' "$*" >&2; "$MDPDSL" "$@"; }
T="experiment tradeoff"

# ---------------------------------------------------------------- Experiment 1: case010, 10x10, T=20, visit only
step "Experiment 1 (case010 = examples/rover_visit.mdp): trade-off, the reference's caps"
# Millisecond solves: time each one 5 times (median).
run $T "$EX/rover_visit.mdp" --sims "$SIMS" --seed "$SEED" --repeat 5 -o "$OUT/exp1" --resume \
    --title "Experiment 1: rover_visit (case010), 10x10, T=20, 3 targets"
run $T "$EX/rover_visit.mdp" --solvers bl_vi_ref --reference-bookkeeping --reference-timing per-episode \
    --sims "$SIMS" --seed "$SEED" --repeat 5 -o "$OUT/exp1/reference-bookkeeping" --resume \
    --title "Experiment 1, the reference's algorithm and bookkeeping"
# The code state of the reference's Experiment 1 data: old heuristic (t + d) and reversed fold.
run $T "$EX/rover_visit.mdp" -p LEG_EXTRA=0 --solvers bl_vi_ref --reference-bookkeeping --reference-timing per-episode \
    --accumulation reversed --sims "$SIMS" --seed "$SEED" --repeat 5 -o "$OUT/exp1/reference-2023-10-03" --resume \
    --title "Experiment 1, the reference's bookkeeping as of its data (t + d heuristic, reversed fold)"
step "Figures 2 and 3: the reward field and an episode"
run render "$EX/rover_visit.mdp" --field -o "$OUT/exp1/field.png"
run render "$EX/rover_visit.mdp" --from x=6,y=7 --bilevel --fidelity declared -o "$OUT/exp1/episode-declared.png" --json \
    --title "Experiment 1 episode from (6,7): flat optimum vs the reference's bi-level heuristic" > "$OUT/exp1/episode-declared.json"
run render "$EX/rover_visit.mdp" --from x=6,y=7 --bilevel --fidelity exact -o "$OUT/exp1/episode-exact.png" --json \
    --title "Experiment 1 episode from (6,7): flat optimum vs the exact bi-level" > "$OUT/exp1/episode-exact.json"

# ---------------------------------------------------------------- Experiment 2
step "Experiment 2 figure (case011 = examples/rover_measure.mdp): episodes"
run render "$EX/rover_measure.mdp" --from x=1,y=4 --bilevel --fidelity declared -o "$OUT/exp2/episode-1-4.png" --json \
    --title "Experiment 2 episode from (1,4) (the reference's seed 22): flat vs reference bi-level" > "$OUT/exp2/episode-1-4.json"
run render "$EX/rover_measure.mdp" --from x=6,y=8 --bilevel --fidelity declared -o "$OUT/exp2/episode-6-8.png" --json \
    --title "Experiment 2 episode from (6,8) (the reference's seed 11): flat vs reference bi-level" > "$OUT/exp2/episode-6-8.json"
run render "$EX/rover_measure.mdp" --from x=6,y=8 --bilevel --fidelity exact -o "$OUT/exp2/episode-6-8-exact.png" --json \
    --title "Experiment 2 episode from (6,8): flat vs exact bi-level" > "$OUT/exp2/episode-6-8-exact.json"
step "Experiment 2 trade-off (case013 = rover_visit -p N=30 -p T=60), the reference's caps"
CASE013=(-p N=30 -p T=60)
CAPS013=(--caps vi=1,5,8,10,15,20,50,100,150,200,300,400,500
         --caps bl_vi=1,10,50,100,150,300,500,1000 --caps bl_vi_ref=1,10,50,100,150,300,500,1000
         --caps qlearning=50,500,5000,50000,60000,90000,100000,2000000
         --caps sarsa=50,500,5000,50000,60000,90000,100000,200000,2000000)
# Value iteration: timings are medians of 3 runs; the TD learners (up to 35 s a run) are timed once.
run $T "$EX/rover_visit.mdp" "${CASE013[@]}" "${CAPS013[@]}" --solvers vi,bl_vi,bl_vi_ref --repeat 3 \
    --sims "$SIMS" --seed "$SEED" -o "$OUT/exp2" --resume --title "Experiment 2: rover_visit -p N=30 -p T=60 (case013), 3 targets"
run $T "$EX/rover_visit.mdp" "${CASE013[@]}" "${CAPS013[@]}" --solvers vi,bl_vi,bl_vi_ref,qlearning,sarsa \
    --sims "$SIMS" --seed "$SEED" -o "$OUT/exp2" --resume --title "Experiment 2: rover_visit -p N=30 -p T=60 (case013), 3 targets"
run $T "$EX/rover_visit.mdp" "${CASE013[@]}" --solvers bl_vi_ref --caps bl_vi_ref=1,10,50,100,150,300,500,1000 \
    --reference-bookkeeping --reference-timing per-episode --sims "$SIMS" --seed "$SEED" \
    -o "$OUT/exp2/reference-bookkeeping" --resume --title "Experiment 2 (case013), the reference's algorithm and bookkeeping"
step "Experiment 2 as the paper words it (examples/rover_measure_drill.mdp: MEASURE and DRILL take 1-3 steps)"
run $T "$EX/rover_measure_drill.mdp" --solvers vi,bl_vi,qlearning,sarsa --caps vi=1,5,8,10,15,20,26,50,100 \
    --caps bl_vi=1,5,10,20,26,50,100 --sims "$SIMS" --seed "$SEED" --repeat 3 -o "$OUT/exp2/worded" --resume \
    --title "Experiment 2 as worded: rover_measure_drill, stochastic 1-3 step MEASURE/DRILL"

# ---------------------------------------------------------------- Experiment 3: vary_grid_size
step "Experiment 3 (vary_grid_size = rover_visit -p N=10..50, T=2N): scaling"
run experiment scaling "$EX/rover_visit.mdp" --sizes 10,20,30,40,50 --sims "$SIMS" --seed "$SEED" --repeat 3 \
    --label '{N}x{N}, T={T}' -o "$OUT/exp3" --resume --title "Experiment 3: rover_visit, 3 targets, N x N grid, T = 2N"
run experiment scaling "$EX/rover_visit.mdp" --sizes 10,20,30,40,50 --solvers bl_vi_ref --reference-bookkeeping \
    --reference-timing per-episode --sims "$SIMS" --seed "$SEED" --label '{N}x{N}, T={T}' \
    -o "$OUT/exp3/reference-bookkeeping" --resume --title "Experiment 3, the reference's algorithm and bookkeeping"
run experiment scaling "$EX/rover_visit.mdp" --sizes 10,20,30,40,50 --solvers backward,bl_backward --sims "$SIMS" \
    --seed "$SEED" --repeat 3 --label '{N}x{N}, T={T}' -o "$OUT/exp3/one-pass" --resume \
    --title "Experiment 3 with one exact backward pass per model (flat and each low level)"

end=$(date +%s)
{
    echo "reproduce_paper.sh: $((end - start)) s wall"
    echo "started $(date -d @"$start" '+%Y-%m-%d %H:%M:%S'), load average at start: $load_start, at end: $(cut -d' ' -f1-3 /proc/loadavg)"
    echo "cpus: $(nproc); commit: $(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo unknown)$(git -C "$ROOT" diff --quiet 2>/dev/null || echo ' (uncommitted changes)')"
    echo "sims: $SIMS, seed: $SEED"
} | tee "$OUT/runtime.txt" >&2
