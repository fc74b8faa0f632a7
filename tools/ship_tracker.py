"""Ship a trained tracker: weights only (no optimiser state) to jitgym/assets/trackers/<name>.pt
and a model card <name>.md with its config, data seeds, training time, hardware and the test
metrics of `jitgym track eval` (passed as a JSON file).

    .venv/bin/python tools/ship_tracker.py runs/track/jittrack/last.pt jittrack runs/eval/jittrack.json
"""

import json
import sys
from pathlib import Path

from jitgym.tracking.model.checkpoint import load_checkpoint, save_checkpoint

src, name, metrics_path = Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3])
ck = load_checkpoint(src)
out = Path("jitgym/assets/trackers")
out.mkdir(parents=True, exist_ok=True)
meta = dict(ck.meta)
save_checkpoint(out / f"{name}.pt", ck.model, meta=meta)
metrics = json.loads(metrics_path.read_text().strip().splitlines()[-1])
tc = meta["train_config"]
comb = metrics.get("combined", metrics)
rows = "\n".join(f"| {k} | {v:.2f} |" if isinstance(v, float) else f"| {k} | {v} |"
                 for k, v in comb.items() if not isinstance(v, (dict, list)))
params = sum(p.numel() for p in ck.model.parameters())
card = f"""# Model card: `{name}`

- **What**: {'JitTrack (SQR, MAR, motion-inspired denoising, drift loss)' if name == 'jittrack' else 'MOTR baseline (JitTrack with every paper component off)'}, {params / 1e6:.2f} M parameters, input 256×144.
- **Config**: `jitgym.tracking.model.config.preset("{tc['preset']}")` (stored in the checkpoint).
- **Data**: `jitgym dataset make --out data/jit --split train` (60 sequences × 200 frames, seed 0, jitter mixed); {meta['data']['sequences']} sequences read.
- **Training**: `jitgym track train --preset {tc['preset']} --out-dir runs/track/{name} --total-steps {tc['total_steps']} --max-minutes {tc['max_minutes']} --threads {tc['threads']} --seed {tc['seed']}`; stopped at step {meta['step']} after {meta['elapsed_s'] / 60:.1f} min on {meta['hardware']} ({meta['device']}), sharing the 2-core machine with another training run and other jobs.
- **Test** (the first 5 sequences, 1,000 frames, of the held-out high-jitter split `jitgym dataset make --out data/jit_high --split test --jitter high`; `jitgym track run --seq data/jit_high/test --tracker {name} --out runs/eval/{name} --no-video` then `jitgym track eval --gt data/jit_high/test --pred runs/eval/{name} --json`):

| metric | value |
| --- | --- |
{rows}

- **Limits**: trained on synthetic PyBullet people only; see docs/tracker.md and the notes of issue 5 for what it does badly.
"""
(out / f"{name}.md").write_text(card)
print(f"shipped {out / (name + '.pt')} ({(out / (name + '.pt')).stat().st_size / 1e6:.1f} MB) and its card")
