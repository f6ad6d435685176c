"""The dropped variant's second round: from OUT/round1's last checkpoint of
``finetune_round.py``, one more identification round (seed SEED, E2 epochs, the data plus
its logs only), then the same benchmark. Writes OUT2/record.json.

Run: ``python second_round.py WORK/c1-a5-0-seedSEED OUT/round1 OUT2 26 2``.
"""
import json, sys, time, dataclasses
from pathlib import Path
import torch
torch.set_num_threads(1)
from flinn.data import Dataset
from flinn.training import load_run, train
from flinn.training.config import load_config
from flinn.training.problem import paper_state_weights
from flinn.evaluation.identification import identification_data
from flinn.evaluation.control_benchmark import BenchmarkConfig, run_control_benchmark
from flinn.systems import get_system

pred, prev, out, e2, seed = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
system = get_system("c1"); sw = paper_state_weights(system)
cfg = load_config(pred / "config.toml")
data = Dataset.load(pred / "data.npz")
model = load_run(prev, which="last").model
loss = dataclasses.replace(cfg.loss, a5=1.0)
t0 = time.perf_counter()
logs = identification_data(model, system, [0.0, 1.0, -1.0, 2.0, -2.0], runs=40, duration=2.0, seed=seed, start_fraction=0.5)
r2 = train(data.concatenate(logs), cfg.replace(loss=loss, epochs=e2, max_minutes=60, learning_rate=5e-4), out / "round2", init=model, progress=False, default_state_weights=sw)
t1 = time.perf_counter()
m = load_run(out / "round2", which="last").model.eval()
bench = run_control_benchmark(m, system, BenchmarkConfig(starts=20, duration=5.0, tracking=False, x_eq=[1.0, 0.26]))
(out / "record.json").write_text(json.dumps({"round2_s": t1 - t0, "closed_loop": bench.to_dict()}, indent=1))
print("done")
