# Pixel dropout on the *test* images only: every pixel set to zero with probability p.
# The paper sweeps the full model; the vision-only row (not in the paper) shows what the noise does to the
# visual stream itself, so that a full model that holds up can be told from noise that does not reach it.
name: noise
order: 5
title: Performance of the CLUE-AI framework on noisy data
dataset: default
seeds: 10
method: clue-ai
test_noise: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]
reference: CLUE-AI  # each variant's levels are compared with its own p = 0 (paired test, Holm within the variant)
variants:
  - {label: CLUE-AI, params: {}}
  - {label: v + att, params: {modalities: [frames], attention: true}}
outputs:
  - {kind: noise_bars, name: noise, paper: noise}
