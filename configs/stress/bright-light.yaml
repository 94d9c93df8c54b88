# Stress: one light with 10^4 x the radiance of the others. The scene configs have no per-light
# radiance list, so this uses Veach's scene (equal power per light, radiance ~ 1/size^2): light
# sizes (0.01, 1, 1, 1) give light 0 exactly 10^4 x the radiance of the other three. All lights form
# ONE integration problem (per_light: false): BSDF sampling + uniform light selection / area sampling.
name: stress-bright-light
stress: bright light (10^4 x radiance)
scene: {type: veach-mis, width: 96, height: 72, light_sizes: [0.01, 1.0, 1.0, 1.0]}
seed: 13
per_light: false
dtype: float64   # float32 light pdfs of tiny lights disagree with their samples (see configs/table1/veach-mis.yaml)
budget: {samples_per_technique: 8, ladder: [2, 8, 16], equal_time: false}
x-techniques:
  bsdf+light: &bsdf_light
    - {type: bsdf}
    - {type: light, selection: uniform, point: uniform-area}
methods:
  - {label: balance, techniques: *bsdf_light, weighting: {method: balance}}
  - {label: power, techniques: *bsdf_light, weighting: {method: power, beta: 2}}
  - {label: Direct, techniques: *bsdf_light, weighting: {method: direct}}
  - {label: Progressive U=1, techniques: *bsdf_light, weighting: {method: progressive, update_step: 1}}
  - {label: Progressive U=2, techniques: *bsdf_light, weighting: {method: progressive, update_step: 2}}
comparisons:
  - {name: Direct vs power (bright light), method: Direct, baseline: power}
