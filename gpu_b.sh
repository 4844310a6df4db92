export PYTHONPATH=$HOME/site:$PWD
for s in "$@"; do
  start=$(date +%s.%N)
  timeout 280 python -m experiments.cli reproduce --solver $s --out /tmp/gpu_full__$s > $OUT/reproduce_$s.log 2>&1
  end=$(date +%s.%N); echo "$s total $(python -c "print(round($end-$start,1))") s" | tee -a $OUT/reproduce_times.txt
  grep "^\[" $OUT/reproduce_$s.log | tail -12
done
cd /tmp && tar czf $OUT/gpu_units_$1.tgz gpu_full__*/units gpu_full__*/config.json gpu_full__*/summary.json 2>/dev/null; ls -la $OUT
