#!/usr/bin/env bash
# Markdown table of the last run of each target from fuzz/logs/*.log (docs/fuzzing.md).
cd "$(dirname "$0")"
echo "| target | seconds | executions | exec/s | corpus (work) | peak RSS MB | result |"
echo "| --- | --- | --- | --- | --- | --- | --- |"
for f in logs/*.log; do
  t=$(basename "$f" .log)
  secs=$(grep -oE '^Done [0-9]+ runs in [0-9]+ second' "$f" | awk '{print $5}')
  execs=$(grep -oE 'stat::number_of_executed_units: *[0-9]+' "$f" | awk '{print $2}')
  rate=$(grep -oE 'stat::average_exec_per_sec: *[0-9]+' "$f" | awk '{print $2}')
  rss=$(grep -oE 'stat::peak_rss_mb: *[0-9]+' "$f" | awk '{print $2}')
  n=$(ls "work/${t%.first}" 2>/dev/null | wc -l)
  if grep -q 'deadly signal\|ERROR: libFuzzer' "$f"; then res="crash (artifact kept)"; else res="no crash, no timeout"; fi
  echo "| $t | ${secs:-stopped} | ${execs:-?} | ${rate:-?} | $n | ${rss:-?} | $res |"
done
