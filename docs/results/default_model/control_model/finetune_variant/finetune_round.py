"""The variant that was tried and dropped: the control model as a fine-tune of the predictor.

From a predictor run (``measure.py c1 0 SEED WORK``: the C1 recipe, a5 = 0): fine-tune with
a5 = 1 for E1 epochs from its best checkpoint, then one identification round (40 loops of
2 s from half the box at x1 = 0, +-1, +-2, seed 1; E2 epochs at 5e-4 on the data plus the
logs), then the benchmark of ``flinn control --system c1 --x-eq 1.0 0.26 --no-tracking`` on
the round's last checkpoint. Writes OUT/record.json.

Run: ``python finetune_round.py WORK/c1-a5-0-seedSEED OUT 26 26`` (one torch thread).
"""
import json, sys, time
from pathlib import Path
import torch
torch.set_num_threads(1)
from flinn.data import Dataset
from flinn.losses import LossWeights
from flinn.training import load_run, train
from flinn.training.config import load_config
from flinn.training.run_folder import RunFolder
from flinn.evaluation.identification import identification_data
from flinn.evaluation.control_benchmark import BenchmarkConfig, run_control_benchmark
from flinn.systems import get_system
from flinn.training.problem import paper_state_weights
import dataclasses

pred, out, e1, e2 = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
a5 = float(sys.argv[5]) if len(sys.argv) > 5 else 1.0
name = sys.argv[6] if len(sys.argv) > 6 else "c1"
x_eq = {"c1": [1.0, 0.26]}.get(name)
system = get_system(name)
cfg = load_config(pred / "config.toml")
data = Dataset.load(pred / "data.npz")
weights = tuple(getattr(cfg.loss, "state_weights", None) or ()) or None
model0 = load_run(pred).model
t0 = time.perf_counter()
loss = dataclasses.replace(cfg.loss, a5=a5)
c1 = cfg.replace(loss=loss, epochs=e1, max_minutes=60)
sw = paper_state_weights(system)
r1 = train(data, c1, out / "finetune", init=model0, progress=False, default_state_weights=sw)
t1 = time.perf_counter()
value = {"c1": 2.0, "c3": 0.2}[name]
targets = [0.0, value / 2, -value / 2, value, -value]
logs = identification_data(r1.model, system, targets, runs=40, duration=2.0, seed=1, start_fraction=0.5)
c2 = cfg.replace(loss=loss, epochs=e2, max_minutes=60, learning_rate=5e-4)
r2 = train(data.concatenate(logs), c2, out / "round1", init=r1.model, progress=False, default_state_weights=sw)
t2 = time.perf_counter()
model = load_run(out / "round1", which="last").model.eval()
res = {}
bench = run_control_benchmark(model, system, BenchmarkConfig(starts=20, duration=5.0, tracking=False, **({"x_eq": x_eq} if x_eq else {})))
res = bench.to_dict()
rec = {"pred": str(pred), "e1": e1, "e2": e2, "a5": a5, "finetune_s": t1 - t0, "round_s": t2 - t1, "closed_loop": res}
(out / "record.json").write_text(json.dumps(rec, indent=1))
print("done", out)
