# One call of the fair comparison (experiments.fair) on one domain: the arms ARMS of ENV at STEPS env steps a
# member, 5 seeds, trained under one TERM deadline T (seconds). The same script run again in the next call
# resumes them from their checkpoints, with the replay unless EXTRA=--no-buffer-checkpoint (for the call
# that finishes them); a program that finishes evaluates its grids inside the call, and a SIGTERM during a
# grid waits for its files (docs/training.md), so T must leave the grids' time (30-80 s) before the call's
# own limit. CALL names the packed files (jobs/prelude.sh's pack).
#
# Hopper's tuned DDPG at 10M env steps, the first step of a longer budget (RESULTS.md: still rising at 5M):
#   ENV=hopper STEPS=10000000 ARMS=DDPG T=480 CALL=c1 bash jobs/fair.sh
#   ENV=hopper STEPS=10000000 ARMS=DDPG T=480 CALL=c2 EXTRA=--no-buffer-checkpoint bash jobs/fair.sh
: "${ENV:?ENV: the domain}" "${STEPS:?STEPS: env steps a member}" "${ARMS:?ARMS: the arms, as --arms takes them}"
: "${T:?T: the TERM deadline in seconds}" "${CALL:?CALL: the name of the packed files}"
source jobs/prelude.sh
name=$(echo "$ARMS" | tr -c 'A-Za-z0-9=.\n' '_')
timeout -s TERM "$T" python -m experiments.fair --envs "$ENV" --steps "$STEPS" --preset fast --ls-iterations 6 \
    --checkpoint-every 0 --eval-inline --arms "$ARMS" --runs /tmp/runs --out "/tmp/parts/$name" ${EXTRA:-} \
    > "$OUT/$CALL.log" 2>&1
echo "exit status $?" >> "$OUT/$CALL.log"
grep -E "wrote .*summary|SIGTERM|rror|exit status" "$OUT/$CALL.log"
pack "$CALL"
