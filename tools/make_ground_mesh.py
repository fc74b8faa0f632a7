"""Write jitgym/assets/ground.obj: a subdivided ground quad (TinyRenderer maps textures affinely
per triangle, so smaller triangles avoid visible seams and clipping artefacts)."""

n, size, tile = 16, 120.0, 4.0
lines = [
    f"# {size:g} m x {size:g} m ground, {n}x{n} cells, texture repeated every {tile:g} m "
    "(made by tools/make_ground_mesh.py)"
]
for j in range(n + 1):
    for i in range(n + 1):
        lines.append(f"v {-size / 2 + size * i / n:.3f} {-size / 2 + size * j / n:.3f} 0.0")
for j in range(n + 1):
    for i in range(n + 1):
        lines.append(f"vt {size * i / n / tile:.4f} {size * j / n / tile:.4f}")
lines.append("vn 0.0 0.0 1.0")
for j in range(n):
    for i in range(n):
        a = j * (n + 1) + i + 1
        b, c, d = a + 1, a + n + 2, a + n + 1
        lines.append(f"f {a}/{a}/1 {b}/{b}/1 {c}/{c}/1")
        lines.append(f"f {a}/{a}/1 {c}/{c}/1 {d}/{d}/1")
open("jitgym/assets/ground.obj", "w").write("\n".join(lines) + "\n")
