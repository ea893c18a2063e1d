"""Times batch_ceiling (all actions, CEILING_PASSES) on synthetic data of the given shapes, twice."""
import json, sys, time

import jax

from curiojax.benchmarks.learn import synthetic
from curiojax.data.file import LearnData
from curiojax.experiment.ceiling import batch_ceiling
from curiojax.learning import learner
n, d, m, A = map(int, sys.argv[1:5])
X, y, Xt, yt = synthetic(n, 2000, d, A)
data = LearnData.create(X, y, Xt, yt)
for rep in range(2):
    t = time.perf_counter()
    r = batch_ceiling(data, tuple(range(A)), m, 10, learner.SVMConfig(), "none")
    print(json.dumps(dict(device=str(jax.devices()[0]), n=n, d=d, m=m, A=A, rep=rep, s=round(time.perf_counter() - t, 2),
                          converged=r["converged"].tolist(), accuracy=[round(float(a), 4) for a in r["accuracy"]])), flush=True)
