#!/usr/bin/env bash
# Run the fuzz targets, two at a time (docs/fuzzing.md). Usage: fuzz/run.sh SECONDS [TARGET...]
# Needs cargo-fuzz (`cargo install cargo-fuzz`); builds the targets with `cargo fuzz build -s none --release`
# (libFuzzer with stable codegen flags: no sanitizer, so no nightly toolchain) and --debug-assertions (overflow
# checks on: an overflow is a finding, docs/fuzzing.md finding 3). Working corpora grow in
# fuzz/work/<target> (seeded from fuzz/corpus/<target> and fuzz/seeds/<target>), logs go to fuzz/logs/, crashes
# to fuzz/artifacts/<target>/.
set -euo pipefail
cd "$(dirname "$0")"
secs=${1:?seconds per target}; shift
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  mapfile -t targets < <(ls fuzz_targets | sed 's/\.rs$//')
fi
cargo fuzz build -s none --release --debug-assertions >/dev/null
bin=target/x86_64-unknown-linux-gnu/release
mkdir -p logs
max_len() {
  case "$1" in
    mcap_read) echo 131072 ;;
    *) echo 65536 ;;
  esac
}
run_one() {
  local t=$1
  mkdir -p "work/$t" "artifacts/$t" corpus/"$t" seeds/"$t"
  "$bin/$t" "work/$t" "corpus/$t" "seeds/$t" -max_total_time="$secs" -timeout=10 -rss_limit_mb=2048 \
    -max_len="$(max_len "$t")" -print_final_stats=1 -artifact_prefix="artifacts/$t/" \
    >"logs/$t.log" 2>&1 || echo "$t: exit $? (see fuzz/logs/$t.log)"
}
i=0
for t in "${targets[@]}"; do
  run_one "$t" &
  i=$((i + 1))
  if [ $((i % 2)) -eq 0 ]; then wait; fi
done
wait
for t in "${targets[@]}"; do
  printf '%-24s ' "$t"
  grep -E 'stat::number_of_executed_units|stat::peak_rss_mb' "logs/$t.log" | tr '\n' ' '
  grep -c -E '^==[0-9]+== ERROR|panicked|deadly signal|timeout|out-of-memory' "logs/$t.log" | sed "s/^/findings-lines:/" || true
done
