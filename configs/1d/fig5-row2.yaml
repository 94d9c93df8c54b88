# Paper Fig. 5 (Sec. 7.4) on OUR sec4-row2 problem: MSE and bias of the Direct and Progressive
# estimators against the number of iterations K, correlated (one sample set for <A> and <b>)
# and uncorrelated (<A> from an independent sample set), with the exact V_opt / K line and the
# known-alpha optimum ("optimal"). Bias: |mean error| over replicas with +-2 SE bars, plus the
# paper's footnote-5 mean absolute error. Paper: 1000 realizations; correlated ~ optimum,
# uncorrelated much worse; Direct bias ~ O(1/K), much lower when correlated.
name: fig5-row2
description: p2 replaced by a broad normal; optimal weights go below Veach's non-negative floor
problem:
  domain: [0.0, 1.0]
  integrand:
    terms:
      - {type: gaussian, loc: 0.5, scale: 0.06}
    integral: 0.866          # F^2 = 0.75, so Veach's bound (Eq. 6) is 0.5 as in the paper
  techniques:
    - {name: p1, type: truncated_normal, loc: 0.25, scale: 0.11, low: 0.0, high: 1.0}
    - {name: p2, type: truncated_normal, loc: 0.5, scale: 0.3, low: 0.0, high: 1.0}
    - {name: p3, type: truncated_normal, loc: 0.75, scale: 0.11, low: 0.0, high: 1.0}
  counts: [1, 1, 1]
methods:
  - {method: balance}
  - {method: control-variate, alpha: exact, label: optimal}
  - {method: direct}
  - {method: progressive, update_step: 1}
  - {method: direct-uncorrelated}
  - {method: progressive-uncorrelated, update_step: 1}
iterations: [1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024]
replicas: 1000
seed: 5
dtype: float64
