# A tiny 1-D lab run that uses the weighting method tests/plugins/mislab_test_plugin registers
# (tests/test_plugins.py runs it end to end). The plugin is imported before the rest is validated.
plugins: [mislab_test_plugin]
name: plugin-blend-1d
problem:
  domain: [0.0, 1.0]
  integrand:
    terms:
      - {type: gaussian, loc: 0.5, scale: 0.1}
  techniques:
    - {name: p1, type: truncated_normal, loc: 0.3, scale: 0.15, low: 0.0, high: 1.0}
    - {name: p2, type: uniform, low: 0.0, high: 1.0}
  counts: [1, 1]
methods:
  - {method: balance}
  - {method: plugin-blend, mix: 0.5}
  - {method: plugin-blend, mix: 1.0, beta: 2, label: blend as power}
  - {method: power, beta: 2}
iterations: [1, 4]
replicas: 400
seed: 2
charts: false
