# Table 1, Dining room (paper Fig. 8, Sec. 8.3): one large area light; Spherical alone (40 samples)
# against Parallel + Spherical and Uniform-area + Spherical (20 + 20), i.e. 40 samples per pixel in
# total everywhere. Baselines: Spherical alone and power Par+Sp.
name: dining-room
description: >
  Dining room: one large area light; Spherical alone (40) vs Parallel + Spherical and
  Uniform area + Spherical (20 + 20 per pixel).
scene: {type: dining-room, width: 192, height: 144}
seed: 3
budget:
  samples_per_technique: 20
  ladder: [2, 4, 8, 16, 32]
  ladder_methods: [Spherical alone, power Par+Sp, Direct Par+Sp, Progressive U=1 Par+Sp, Progressive U=2 Par+Sp,
                   Progressive U=4 Par+Sp, Direct UniArea+Sp]
x-techniques:
  par+sp: &par_sp
    - {type: light, selection: uniform, point: parallel}
    - {type: light, selection: uniform, point: spherical}
  uni+sp: &uni_sp
    - {type: light, selection: uniform, point: uniform-area}
    - {type: light, selection: uniform, point: spherical}
methods:
  - label: Spherical alone
    techniques: [{type: light, selection: uniform, point: spherical}]
    samples_per_technique: 40
    weighting: {method: technique, index: 0}
  - {label: power Par+Sp, techniques: *par_sp, weighting: {method: power, beta: 2}}
  - {label: balance Par+Sp, techniques: *par_sp, weighting: {method: balance}}
  - {label: Direct Par+Sp, techniques: *par_sp, weighting: {method: direct}}
  - {label: Progressive U=1 Par+Sp, techniques: *par_sp, weighting: {method: progressive, update_step: 1}}
  - {label: cross-fit Par+Sp, techniques: *par_sp, weighting: {method: cross-fit, folds: 8}}
  - {label: Progressive U=2 Par+Sp, techniques: *par_sp, weighting: {method: progressive, update_step: 2}}
  - {label: Progressive U=4 Par+Sp, techniques: *par_sp, weighting: {method: progressive, update_step: 4}}
  - {label: power UniArea+Sp, techniques: *uni_sp, weighting: {method: power, beta: 2}}
  - {label: balance UniArea+Sp, techniques: *uni_sp, weighting: {method: balance}}
  - {label: Direct UniArea+Sp, techniques: *uni_sp, weighting: {method: direct}}
comparisons:
  - {name: Direct Par+Sp vs Spherical alone, method: Direct Par+Sp, baseline: Spherical alone,
     paper: 2.12, paper_equal_time: 3.40, paper_overhead: -0.3053}
  - {name: Direct Par+Sp vs power Par+Sp, method: Direct Par+Sp, baseline: power Par+Sp,
     paper: 10.05, paper_equal_time: 9.99, paper_overhead: 0.0594}
  - {name: Progressive U=1 Par+Sp vs Spherical alone, method: Progressive U=1 Par+Sp, baseline: Spherical alone,
     paper: 1.27, paper_equal_time: 1.87, paper_overhead: -0.1217}
  - {name: Progressive U=1 Par+Sp vs power Par+Sp, method: Progressive U=1 Par+Sp, baseline: power Par+Sp,
     paper: 6.00, paper_equal_time: 5.48, paper_overhead: 0.3392}
  - {name: Progressive U=2 Par+Sp vs Spherical alone, method: Progressive U=2 Par+Sp, baseline: Spherical alone,
     paper: 1.03, paper_equal_time: 1.87, paper_overhead: -0.2043}
  - {name: Progressive U=2 Par+Sp vs power Par+Sp, method: Progressive U=2 Par+Sp, baseline: power Par+Sp,
     paper: 4.88, paper_equal_time: 4.92, paper_overhead: 0.2133}
  - {name: Progressive U=4 Par+Sp vs Spherical alone, method: Progressive U=4 Par+Sp, baseline: Spherical alone,
     paper: 0.74, paper_equal_time: 1.50, paper_overhead: -0.2609}
  - {name: Progressive U=4 Par+Sp vs power Par+Sp, method: Progressive U=4 Par+Sp, baseline: power Par+Sp,
     paper: 3.50, paper_equal_time: 4.40, paper_overhead: 0.1270}
  - {name: Direct UniArea+Sp vs Spherical alone, method: Direct UniArea+Sp, baseline: Spherical alone}
  - {name: Direct Par+Sp vs Direct UniArea+Sp, method: Direct Par+Sp, baseline: Direct UniArea+Sp}
  - {name: cross-fit Par+Sp vs power Par+Sp, method: cross-fit Par+Sp, baseline: power Par+Sp}
  - {name: cross-fit Par+Sp vs Spherical alone, method: cross-fit Par+Sp, baseline: Spherical alone}
