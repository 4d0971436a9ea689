"""Check MyController's gains on the design's linear models before flying them.

    python examples/my_controller/check_gains.py [fmus/design/gain_schedule.json]

For every scheduled speed, the cycle-averaged model of gain_schedule.json (A, B, C;
docs/design-outputs.md) is augmented with the integrals of the output errors (vx, vz,
chi; docs/model.md section 6), closed with the law of MyController.py, sampled once a half
wingbeat (zero-order hold) with the measurement one update old (the wingbeat mean lags by
about half a wingbeat). Prints the largest eigenvalue modulus per speed (< 1: stable) and
exits with 1 if any speed is unstable.
"""
import json
import sys
from pathlib import Path

import numpy as np
from scipy.linalg import expm

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import MyController as law  # noqa: E402  (its gains)


def gain_matrices(g=law):
    """The law as u - u_trim = -K x - K_I z, x = (u, w, q, chi), z = integrals of C x."""
    K_y = np.zeros((3, 3))                       # on y = (vx, vz, chi) deviations
    K_y[0, 1] = -g.K_VZ                          # f
    K_y[1, 2] = -g.K_CHI                         # phi0
    K_y[2, 0] = -g.K_VX                          # alpha0
    K_I = np.zeros((3, 3))
    K_I[0, 1], K_I[1, 2], K_I[2, 0] = -g.KI_VZ, -g.KI_CHI, -g.KI_VX
    K_q = np.zeros((3, 4))
    K_q[1, 2] = -g.K_Q
    return K_y, K_q, K_I


def spectral_radius(point, g=law):
    """Largest |eigenvalue| of the sampled closed loop at one schedule point."""
    A, B, C = (np.array(point[k]) for k in ("A", "B", "C"))
    T = 0.5 / point["trim"]["f"]                 # one update a half wingbeat
    K_y, K_q, K_I = gain_matrices(g)
    K = np.hstack([K_y @ C + K_q, K_I])          # on the augmented state (x, z)
    Aa = np.block([[A, np.zeros((4, 3))], [C, np.zeros((3, 3))]])
    Ba = np.vstack([B, np.zeros((3, 3))])
    M = expm(np.block([[Aa, Ba], [np.zeros((3, 10))]]) * T)
    Ad, Bd = M[:7, :7], M[:7, 7:]
    closed = np.block([[Ad, -Bd @ K], [np.eye(7), np.zeros((7, 7))]])
    return float(np.max(np.abs(np.linalg.eigvals(closed))))


def main(path="fmus/design/gain_schedule.json"):
    points = json.loads(Path(path).read_text())["points"]
    worst = 0.0
    for p in points:
        r = spectral_radius(p)
        worst = max(worst, r)
        print(f"U = {p['speed']:.2f} m/s: max |eig| = {r:.4f} "
              f"({'stable' if r < 1 else 'UNSTABLE'})")
    print("all stable" if worst < 1 else "UNSTABLE at some speed: change the gains")
    return 0 if worst < 1 else 1


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
