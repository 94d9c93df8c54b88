# A tiny rendering experiment that uses what tests/plugins/mislab_test_plugin registers
# (tests/test_plugins.py runs it end to end). The plugin is imported before the rest is validated.
plugins: [mislab_test_plugin]
name: plugin-box
scene: {type: plugin-box, width: 12, height: 9}
seed: 1
reference: {light_samples: 4, batches: 2}
budget: {samples_per_technique: 2, equal_time: false}
methods:
  - label: balance
    techniques:
      - {type: light, selection: uniform, point: plugin-swapped-area}
      - {type: bsdf}
    weighting: {method: balance}
  - label: blend
    techniques:
      - {type: light, selection: uniform, point: plugin-swapped-area}
      - {type: bsdf}
    weighting: {method: plugin-blend, mix: 0.5}
