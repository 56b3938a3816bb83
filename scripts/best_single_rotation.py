"""The level of the plateau in docs/whole-sphere.md: the smallest mean rotation error that one rotation,
predicted for every view, can reach on the GT rotations of an object in a scene's first N images (a random
search over unit quaternions, then a shrinking local search; seeded). Prints it beside the identity's
(R0 = I) mean error.

Usage: python3 scripts/best_single_rotation.py SCENE_DIR OBJ_ID N
"""

import json
import math
import random
import sys


def matrix(q):
    w, x, y, z = q
    return [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]


def angle(a, b):
    tr = sum(a[k] * b[k] for k in range(9))
    return math.degrees(math.acos(max(-1.0, min(1.0, (tr - 1) / 2))))


def unit(q):
    n = math.sqrt(sum(v * v for v in q))
    return [v / n for v in q]


def main(scene_dir, obj_id, n):
    gt = json.load(open(f"{scene_dir}/scene_gt.json"))
    rs = [next(x for x in gt[str(i)] if x["obj_id"] == obj_id)["cam_R_m2c"] for i in range(n)]
    mean_error = lambda q: sum(angle(matrix(q), r) for r in rs) / len(rs)
    rng = random.Random(0)
    best = min((unit([rng.gauss(0, 1) for _ in range(4)]) for _ in range(5000)), key=mean_error)
    best_error, step = mean_error(best), 0.2
    for it in range(3000):
        q = unit([b + rng.gauss(0, step) for b in best])
        e = mean_error(q)
        if e < best_error:
            best, best_error = q, e
        if it % 500 == 499:
            step /= 2
    identity = sum(angle([1, 0, 0, 0, 1, 0, 0, 0, 1], r) for r in rs) / len(rs)
    print(f"{n} views of object {obj_id}: best single rotation mean RE {best_error:.1f}°, identity {identity:.1f}°")


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
