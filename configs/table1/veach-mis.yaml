# Table 1, Veach's scene (paper Fig. 9, Sec. 8.4): four glossy plates, four lights of increasing size;
# BSDF sampling + light area sampling, estimated per light (each light its own integration problem,
# the per-light results summed), 10 samples per light per technique per pixel. Baseline: power.
name: veach-mis
description: >
  Veach's scene: BSDF + light (uniform area) sampling, one problem per light, contributions summed;
  10 samples per light per technique per pixel.
scene: {type: veach-mis, width: 192, height: 144}
seed: 4
per_light: true
# float64: in float32 the uniform-area light technique's pdf() returned 0 for about 1 in 10^5 of its
# own samples of the 5 cm light (f > 0), each such sample becoming a firefly under balance/optimal
# weights (measured: 2 of 200k samples at one pixel; 0 in float64). See own_pdf_zero_samples.
dtype: float64
budget:
  samples_per_technique: 10
  ladder: [2, 4, 8, 16, 32]
x-techniques:
  bsdf+light: &bsdf_light
    - {type: bsdf}
    - {type: light, selection: uniform, point: uniform-area}
methods:
  - {label: power BSDF+Light, techniques: *bsdf_light, weighting: {method: power, beta: 2}}
  - {label: balance BSDF+Light, techniques: *bsdf_light, weighting: {method: balance}}
  - {label: Direct BSDF+Light, techniques: *bsdf_light, weighting: {method: direct}}
  - {label: Progressive U=1 BSDF+Light, techniques: *bsdf_light, weighting: {method: progressive, update_step: 1}}
  - {label: cross-fit BSDF+Light, techniques: *bsdf_light, weighting: {method: cross-fit, folds: 8}}
  - {label: Progressive U=2 BSDF+Light, techniques: *bsdf_light, weighting: {method: progressive, update_step: 2}}
  - {label: Progressive U=4 BSDF+Light, techniques: *bsdf_light, weighting: {method: progressive, update_step: 4}}
comparisons:
  - {name: Direct vs power BSDF+Light, method: Direct BSDF+Light, baseline: power BSDF+Light,
     paper: 1.02, paper_equal_time: 1.02, paper_overhead: 0.0502}
  - {name: Progressive U=1 vs power BSDF+Light, method: Progressive U=1 BSDF+Light, baseline: power BSDF+Light,
     paper: 1.03, paper_equal_time: 0.77, paper_overhead: 0.3824}
  - {name: Progressive U=2 vs power BSDF+Light, method: Progressive U=2 BSDF+Light, baseline: power BSDF+Light,
     paper: 1.04, paper_equal_time: 0.86, paper_overhead: 0.2088}
  - {name: Progressive U=4 vs power BSDF+Light, method: Progressive U=4 BSDF+Light, baseline: power BSDF+Light,
     paper: 1.03, paper_equal_time: 0.94, paper_overhead: 0.1471}
  - {name: balance vs power BSDF+Light, method: balance BSDF+Light, baseline: power BSDF+Light}
  - {name: cross-fit BSDF+Light vs power BSDF+Light, method: cross-fit BSDF+Light, baseline: power BSDF+Light}
