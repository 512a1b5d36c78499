#!/usr/bin/env bash
# Side by side: the direct-solution benchmark and a short training under two revisions of stlc,
# alternated on the same machine, so that a refactoring can be checked to keep the figures.
#
#   bash benchmarks/revisions.sh OLD_REV [NEW_REV=working tree] [DATASET_DIR]
#
# Each revision runs `benchmarks/direct.py --episodes 100 --single 10 --naive 0` twice; with a
# dataset directory (e.g. runs/cs1-rnn/dataset from `stlc synth specs/cs1.stl`), also
# `stlc train --epochs 20 --dagger-rounds 1 --dagger-size 100 --workers 2` twice. Prints the rows.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
old=$1; new=${2:-}; dataset=${3:-}
work=$(mktemp -d)
git -C "$root" worktree add -q "$work/old" "$old"
if [ -n "$new" ]; then git -C "$root" worktree add -q "$work/new" "$new"; trees=("$work/old" "$work/new")
else trees=("$work/old" "$root"); fi
trap 'git -C "$root" worktree remove --force "$work/old"; [ -n "$new" ] && git -C "$root" worktree remove --force "$work/new"; rm -rf "$work"' EXIT
for round in 1 2; do
  for tree in "${trees[@]}"; do
    # run from the tree itself: python puts the working directory first on sys.path
    (cd "$tree" && python3 benchmarks/direct.py --episodes 100 --single 10 --naive 0 --batch 50 \
        --output "$work/direct.md" > /dev/null)
    echo "== $(git -C "$tree" rev-parse --short HEAD)$([ "$tree" = "$root" ] && echo ' + working tree'), round $round"
    grep -E '^\| cs[12] \| ours' "$work/direct.md"
    if [ -n "$dataset" ]; then
      (cd "$tree" && python3 -m stlc train "$dataset" --out "$work/m.pt" --epochs 20 --dagger-rounds 1 \
          --dagger-size 100 --workers 2 --force --json | python3 -c \
          'import json, sys; d = json.loads(sys.stdin.readline()); print("train", round(d["train_seconds"], 1), "s, validation", [round(s["validation_loss"], 5) for s in d["stages"]])')
    fi
  done
done
