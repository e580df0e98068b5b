# Exact two-sided permutation test on run means: perm.py 0.80,0.55,0.70,0.55 0.84,0.91,1.00,1.00
import itertools, sys
one = [float(x) for x in sys.argv[1].split(',')]
fleet = [float(x) for x in sys.argv[2].split(',')]
pool = one + fleet
obs = sum(fleet)/len(fleet) - sum(one)/len(one)
n = 0; tot = 0
for idx in itertools.combinations(range(len(pool)), len(fleet)):
    f = [pool[i] for i in idx]; o = [pool[i] for i in range(len(pool)) if i not in idx]
    d = sum(f)/len(f) - sum(o)/len(o)
    tot += 1; n += abs(d) >= abs(obs) - 1e-12
print(f"difference {obs:.3f}, two-sided exact permutation p = {n}/{tot} = {n/tot:.3f}")
