# Profiles scale every spec. `seeds` caps the spec's seed count; `params` override a method's
# parameters (keyed by method name); `datasets` say where a spec's named dataset lives (under
# --data-dir) and how to simulate it when absent (keyword arguments of clue_ai.sim.generate_dataset).
paper:
  description: The paper's setting — 10 seeds, 40 epochs, the 249-episode dataset. Meant for a GPU.
  seeds: 10
  datasets:
    default: {path: sim-paper, simulate: {seed: 0}}  # the paper's 249 episodes
quick:
  description: A reduced setting for a laptop CPU — fewer seeds, epochs and episodes.
  seeds: 2
  params:
    clue-ai: {epochs: 12}
    violet-lstm: {epochs: 12}
    ipca-hmm: {audio_params: {epochs: 12}}
  datasets:
    default: {path: sim-quick, simulate: {per_class: 6, seed: 0}}
