"""Prints the answers `worked.rs` checks, from implementations not written here.

Run: python3 analysis/tests/reference.py (scipy 1.17.1, statsmodels 0.15.0, pandas; numpy's
default_rng(7) makes the same trials everywhere).
"""
import numpy as np, pandas as pd
from scipy import stats
from statsmodels.stats.anova import AnovaRM
np.set_printoptions(precision=17)
times = [[41.0,40.2,44.9],[38.5,40.9,45.3],[39.1,39.8,43.0]]
# 7 participants x 3 methods x 2 trials each (raw trials, averaged by AnovaRM)
rng = np.random.default_rng(7)
rows=[]
for p in range(7):
    base = rng.normal(40, 3)
    for m, eff in enumerate([0.0, 1.2, 5.0]):
        for t in range(2):
            rows.append(dict(participant=p, method=m, time=round(base+eff+rng.normal(0,2),2)))
df = pd.DataFrame(rows)
print("trials =", [[r['participant'], r['method'], r['time']] for r in rows])
res = AnovaRM(df, 'time', 'participant', within=['method'], aggregate_func='mean').fit()
print(res.anova_table.to_string())
t = res.anova_table
print(repr(float(t['F Value'].iloc[0])), repr(float(t['Pr > F'].iloc[0])))
means = df.groupby(['participant','method'])['time'].mean().unstack()
g = [means[m].values for m in range(3)]
print("means =", means.values.tolist())
r = stats.tukey_hsd(*g)
ci = r.confidence_interval(0.95)
for a in range(3):
    for b in range(a+1,3):
        print(a,b,repr(float(r.statistic[a,b])),repr(float(r.pvalue[a,b])),repr(float(ci.low[a,b])),repr(float(ci.high[a,b])))
# small example
d2 = pd.DataFrame([dict(participant=i,method=m,time=times[i][m]) for i in range(3) for m in range(3)])
r2 = AnovaRM(d2,'time','participant',within=['method']).fit().anova_table
print("small", repr(float(r2['F Value'].iloc[0])), repr(float(r2['Pr > F'].iloc[0])))
# Likert with ties: 7 participants x 3 methods
lik = [[5,6,6],[4,4,6],[6,5,7],[3,5,5],[5,5,5],[4,6,7],[6,6,6]]
L=np.array(lik)
fr = stats.friedmanchisquare(L[:,0],L[:,1],L[:,2])
print("friedman", repr(float(fr.statistic)), repr(float(fr.pvalue)))
dl = pd.DataFrame([dict(participant=i,method=m,q=lik[i][m]) for i in range(7) for m in range(3)])
rl = AnovaRM(dl,'q','participant',within=['method']).fit().anova_table
print("likert anova", repr(float(rl['F Value'].iloc[0])), repr(float(rl['Pr > F'].iloc[0])))
# unequal groups tukey
ga=[1.1,2.3,1.9,2.8]; gb=[3.0,3.9,2.7]; gc=[2.2,1.4,2.0,2.6,1.8]
r3=stats.tukey_hsd(ga,gb,gc); c3=r3.confidence_interval(0.95)
for a in range(3):
    for b in range(a+1,3):
        print("uneq",a,b,repr(float(r3.statistic[a,b])),repr(float(r3.pvalue[a,b])),repr(float(c3.low[a,b])),repr(float(c3.high[a,b])))
