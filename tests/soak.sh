#!/usr/bin/env bash
# Soak: the whole suite N times in a row (default 3) while a CPU burner keeps one core busy;
# one line per run (result and wall time), exit 1 when any run failed.
#
#   tests/soak.sh            # 3 runs, as `make test` runs them (-n 2 --dist loadfile)
#   tests/soak.sh 5          # 5 runs
#   SOAK_BURNERS=0 tests/soak.sh 1               # no burner (an idle-machine timing)
#   SOAK_PYTEST_ARGS="tests/test_faults_load.py" tests/soak.sh 30   # one file 30 times
#
# Each run's output is kept in build/soak/run-K.txt (its last lines are the summary).
set -uo pipefail
cd "$(dirname "$0")/.."
runs="${1:-3}"
burners="${SOAK_BURNERS:-1}"
workers="${TEST_WORKERS:-2}"
py=.venv/bin/python
[ -x "$py" ] || { echo "no .venv: run make venv first"; exit 2; }
read -r -a extra <<< "${SOAK_PYTEST_ARGS:-}"
out=build/soak
mkdir -p "$out"

pids=()
stop_burners() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null; wait "$p" 2>/dev/null; done; }
trap stop_burners EXIT
for _ in $(seq 1 "$burners"); do
    "$py" -c 'while True: pass' &
    pids+=("$!")
done
echo "soak: $runs run(s) of the suite, $burners CPU burner(s) (pids ${pids[*]:-none}), -n $workers"

failed=0
for k in $(seq 1 "$runs"); do
    start=$(date +%s.%N)
    "$py" -m pytest -q -n "$workers" --dist loadfile -p no:cacheprovider "${extra[@]}" \
        > "$out/run-$k.txt" 2>&1
    rc=$?
    end=$(date +%s.%N)
    secs=$(awk -v a="$start" -v b="$end" 'BEGIN { printf "%.0f", b - a }')
    summary=$(grep -E "(passed|failed|error)" "$out/run-$k.txt" | tail -1)
    status=$([ "$rc" -eq 0 ] && echo green || echo RED)
    printf 'run %d/%d: %s in %dm%02ds (exit %d): %s\n' \
        "$k" "$runs" "$status" $((secs / 60)) $((secs % 60)) "$rc" "$summary"
    [ "$rc" -eq 0 ] || failed=$((failed + 1))
done
echo "soak: $((runs - failed)) of $runs runs green"
[ "$failed" -eq 0 ]
