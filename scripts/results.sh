#!/bin/sh
# The results page docs/results/learners.md: PPO, NAC-CG, NAC LSTD-Q (linear policy) and ARS,
# 5 seeds each at 1M env steps, as a table of IQM [95% CI] (docs/results/learners-table.md, which
# the page copies), the performance profiles (docs/results/learners-profile.svg) and one plot of
# the training curves with 95% bootstrap bands (docs/results/learners.svg).
#
#   scripts/results.sh            train what is missing, then write the table and the plot
#   scripts/results.sh train      only train (finished seeds are skipped, stopped ones resume)
#   scripts/results.sh report     only write the table and the plot from the trained groups
#
# Environment: WALKER (the binary, default `walker`), OUT (where the groups go, default
# runs/results), SEEDS (default 1-5), STEPS (default 1000000), DOCS (default docs/results).
set -eu

WALKER=${WALKER:-walker}
OUT=${OUT:-runs/results}
SEEDS=${SEEDS:-1-5}
STEPS=${STEPS:-1000000}
DOCS=${DOCS:-docs/results}
WHAT=${1:-all}

# name:config, one learner a line.
LEARNERS="ppo:configs/ppo.toml nac-cg:configs/nac.toml lstd-q:configs/nac-linear.toml ars:configs/ars.toml"

groups=""
for l in $LEARNERS; do
    groups="$groups $OUT/${l%%:*}"
done

if [ "$WHAT" = all ] || [ "$WHAT" = train ]; then
    for l in $LEARNERS; do
        "$WALKER" train --config "${l#*:}" --seeds "$SEEDS" --steps "$STEPS" \
            --out "$OUT" --name "${l%%:*}"
    done
fi

if [ "$WHAT" = all ] || [ "$WHAT" = report ]; then
    mkdir -p "$DOCS"
    # shellcheck disable=SC2086 # one argument per group
    "$WALKER" eval $groups --markdown --profile "$DOCS/learners-profile.svg" > "$DOCS/learners-table.md"
    # shellcheck disable=SC2086
    "$WALKER" plot $groups -o "$DOCS/learners.svg" --title "training return, IQM over seeds"
    echo "wrote $DOCS/learners-table.md, $DOCS/learners-profile.svg and $DOCS/learners.svg;" \
        "paste the table into docs/results/learners.md"
fi
