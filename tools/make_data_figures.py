"""docs/img/dataset_grid.png: sample frames of the synthetic test split with their GT boxes.

Run after `jitgym dataset make --out data/jit --split test`:
    .venv/bin/python tools/make_data_figures.py data/jit/test
"""

import sys
from pathlib import Path

import cv2
import numpy as np

from jitgym.tracking.data.motchallenge import read_motchallenge_sequence
from jitgym.viz import draw_box, put_text, upscale

root = Path(sys.argv[1] if len(sys.argv) > 1 else "data/jit/test")
seqs = sorted(p for p in root.iterdir() if p.is_dir())[:6]
tiles = []
for k, seq_dir in enumerate(seqs):
    seq = read_motchallenge_sequence(seq_dir)
    t = 40 + 25 * k
    img = cv2.imread(str(seq.image_path(t)))[:, :, ::-1]
    tile = upscale(np.ascontiguousarray(img), 2)
    for box, vis in zip(seq.boxes[t], seq.visibility[t], strict=True):
        color = (40, 220, 40) if vis >= 0.5 else (240, 160, 40)
        draw_box(tile, box, color, scale=2)
    shake = seq.shake_deg[t - 1]
    put_text(tile, f"{seq.name} frame {t}  shake {shake:.1f} deg  {len(seq.ids[t])} people")
    tiles.append(tile)
rows = [np.hstack(tiles[i : i + 2]) for i in range(0, len(tiles), 2)]
grid = np.vstack(rows)
Path("docs/img").mkdir(parents=True, exist_ok=True)
cv2.imwrite("docs/img/dataset_grid.png", grid[:, :, ::-1])
print("wrote docs/img/dataset_grid.png", grid.shape)
