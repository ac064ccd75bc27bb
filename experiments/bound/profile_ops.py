"""Profile: cost of each numpy op of one backward stage block (typical urban sizes).

Each op writes into a preallocated buffer from constant inputs (repeating an in-place
multiply by a fraction drives the values into denormals and times those instead)."""
import time

import numpy as np

rng = np.random.default_rng(0)
K, nv, nd = 60, 24, 60
L = nd + 40
value = (100 * rng.random((151, L))).astype(np.float32)
windows = np.lib.stride_tricks.sliding_window_view(value, nd + 1, axis=1)
i_next = rng.integers(0, 151, (K, nv))
start = rng.integers(0, 39, (K, nv))
frac = rng.random((K, nv, 1)).astype(np.float32)
fuel = rng.random((K, nv, 1)).astype(np.float32)
buf = np.empty((K, nv, nd), dtype=np.float32)


def t(label, fn, n=300):
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    print(f"{label:40s} {(time.perf_counter() - t0) / n * 1e6:8.1f} us")


g = windows[i_next, start]
lo, hi = g[:, :, :-1], g[:, :, 1:]
t("gather windows (K,nv,nd+1)", lambda: windows[i_next, start])
t("subtract views -> buf", lambda: np.subtract(hi, lo, out=buf))
t("multiply buf * frac(K,nv,1) -> buf2", lambda: np.multiply(lo, frac, out=buf))
t("add fuel(K,nv,1)", lambda: np.add(lo, fuel, out=buf))
t("add view", lambda: np.add(lo, hi, out=buf))
t("min axis0", lambda: buf.min(axis=0))
t("argmin axis0", lambda: buf.argmin(axis=0))
print("elements", K * nv * nd, "-> ns/element for 100 us:", 100e3 / (K * nv * nd))

print("--- contiguous variant")
win_nd = np.lib.stride_tricks.sliding_window_view(value, nd, axis=1)
t("gather lo (K,nv,nd)", lambda: win_nd[i_next, start])
glo = win_nd[i_next, start]
ghi = win_nd[i_next, start + 1]
t("repeat frac to full", lambda: np.repeat(frac, nd, axis=2))
ff = np.repeat(frac, nd, axis=2)
fu = np.repeat(fuel, nd, axis=2)
t("subtract contiguous", lambda: np.subtract(ghi, glo, out=buf))
t("multiply contiguous", lambda: np.multiply(glo, ff, out=buf))
t("add contiguous", lambda: np.add(glo, fu, out=buf))
t("fma-like: glo*(1-f)+ghi*f via 2 ops",
  lambda: (np.multiply(ghi, ff, out=buf), np.add(buf, glo, out=buf)))
