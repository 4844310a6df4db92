set -x
bash .whl/p3/stage.sh >/dev/null && bash .whl/p3/install.sh > $OUT/install.log 2>&1; tail -2 $OUT/install.log
export PYTHONPATH=$HOME/site:$PWD
nvidia-smi --query-gpu=name,memory.total --format=csv
python -c "import diffcodesign.precompile as p; p.main()" > $OUT/precompile.log 2>&1; tail -3 $OUT/precompile.log
timeout 200 python -m pytest -q -p no:cacheprovider tests/test_gpu.py > $OUT/gpu_tests.log 2>&1; tail -15 $OUT/gpu_tests.log
timeout 330 python -m experiments.cli bench --device cuda --json $OUT/bench_gpu.json > $OUT/bench_gpu.log 2>&1; tail -22 $OUT/bench_gpu.log
