"""Generate the shipped ground textures (deterministic)."""

import cv2
import numpy as np

rng = np.random.default_rng(7)
S = 128


def noise(scale):
    n = rng.random((S // scale + 1, S // scale + 1))
    return cv2.resize(n, (S, S), interpolation=cv2.INTER_CUBIC)


out = "jitgym/assets/textures/"
# grass
g = 0.6 * noise(16) + 0.4 * noise(4)
img = np.stack([40 + 40 * g, 110 + 60 * g, 40 + 30 * g], -1)
cv2.imwrite(out + "ground_grass.png", img[..., ::-1].clip(0, 255).astype(np.uint8))
# asphalt
a = 0.5 * noise(8) + 0.5 * rng.random((S, S))
v = 70 + 40 * a
cv2.imwrite(out + "ground_asphalt.png", np.stack([v, v, v + 5], -1).clip(0, 255).astype(np.uint8))
# sand
s = 0.7 * noise(32) + 0.3 * rng.random((S, S))
img = np.stack([170 + 40 * s, 150 + 35 * s, 110 + 30 * s], -1)
cv2.imwrite(out + "ground_sand.png", img[..., ::-1].clip(0, 255).astype(np.uint8))
# paving tiles
t = np.full((S, S, 3), 150.0)
t += 20 * noise(8)[..., None]
t[::32, :] = 90
t[:, ::32] = 90
t[1::32, :] = 90
t[:, 1::32] = 90
cv2.imwrite(out + "ground_tiles.png", t.clip(0, 255).astype(np.uint8))
