# Hopper's deeper set, its parts still to train: the study of exploration (PR and NR x none / OU / parameter
# noise, alpha 0.1, N 10: 18 members, one program) and the N sweep without N 10, whose cell the study's
# parameter-noise members hold (N 1, 2 and 5 as one program of 18 members, N 20 as one of 6). The three
# programs run at once under one TERM deadline T (seconds); the same script run again in the next call
# resumes them from their checkpoints, with the replay unless EXTRA=--no-buffer-checkpoint (for the call
# that finishes them). A program that finishes evaluates its mass grid inside the call, and a SIGTERM
# during that grid waits for its files (docs/training.md), so T must leave the grid's time (about 80 s on
# an H200) before the call's own limit.
#
#   T=470 CALL=c1 bash jobs/hopper-deeper.sh
#   T=470 CALL=c2 EXTRA=--no-buffer-checkpoint bash jobs/hopper-deeper.sh
: "${T:?T: the TERM deadline in seconds}" "${CALL:?CALL: the name of the packed files}"
source jobs/prelude.sh
H="python -m experiments.hopper_ablation --preset fast --ls-iterations 6 --seeds 3 --alphas 0.1 --eval-inline \
    --checkpoint-every 0 --memory-fraction 0.3 --methods pr,nr ${EXTRA:-}"
for part in "expl --explorations none,ou,param" "n125 --ratios 1,2,5" "n20 --ratios 20"; do
    set -- $part
    name=$1; shift
    timeout -s TERM "$T" $H "$@" --runs /tmp/runs/$name --out /tmp/parts/$name 2>&1 | sed -u "s/^/[$name] /" &
done > "$OUT/$CALL.log"
wait
grep -E "wrote .*summary|SIGTERM|error" "$OUT/$CALL.log"
pack "$CALL"
