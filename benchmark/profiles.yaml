# Profiles scale every spec. `seeds` caps the spec's seed count; `params` override a method's
# parameters (keyed by method name); `datasets` say where a spec's named dataset lives (under
# --data-dir) and how to simulate it when absent (keyword arguments of clue_ai.sim.generate_dataset).
paper:
  description: The paper's setting — 10 seeds, 40 epochs, the 249-episode dataset. Meant for a GPU.
  seeds: 10
  require_pretrained: true  # the paper's backbones are ImageNet-pretrained; --allow-random-weights overrides
  datasets:
    default: {path: sim-paper, simulate: {seed: 0}}  # the paper's 249 episodes
quick:
  description: >-
    A reduced setting for a 2-core CPU that still resolves differences: 10 episodes per class filmed
    at 320×240 (the same view as 640×480 — frames are centre-cropped and scaled to 224×224 either
    way — at a quarter of the rendering cost), half of them tested, 3 seeds: every row of every
    table pools 3 × 35 = 105 test predictions (the paper's 10 seeds × 50 = 500). CLUE-AI trains 30
    epochs at lr 5e-4 in batches of 4 with a 256-unit LSTM (the paper: 40 epochs of 13 steps at 1e-4,
    512 units; with 35 training episodes, 12 epochs at 1e-3 with 512 units left the fused model below
    the gripper stream alone, and 30 epochs with 512 units do not fit the demo's 20 minutes), with the
    LSTM's input projection in bf16 where the CPU has bf16 units (fp32 master weights and Adam state);
    the paper's lr 1e-4, batch 16, 512 units and fp32 stay the defaults everywhere else. The visual
    stream is EfficientNet-Lite0 with the ImageNet weights that install with the suite (the paper's
    VGG16 needs torchvision's checkpoint, which cannot be downloaded on every machine; the feature
    extraction and time tables keep the paper's four backbones beside it, with whichever weights are
    found). Three choices make the visual stream learn from 35 training episodes
    (docs/benchmark.md measures each): backbone maps average-pooled to one value per channel (pooling:
    avg; VGG16 512 instead of 25 088 features), visual features taken as their change since the
    episode's first frame (frame_reference: first), and each stream's output dropped with probability
    0.3 in training (stream_dropout), so that the fusion learns from every stream and not only from
    the one it memorises first. The backbones run eagerly (trunk: eager): compiling a trunk costs
    15–30 s per worker and backbone, more than it saves on this profile's few thousand frames. The
    noise sweep tests every other level of the paper's (p = 0, 0.2, …, 0.8): each noisy level
    extracts every test frame once, one corrupted recording shared by every seed and method.
  seeds: 3
  test_size: 0.5
  test_noise: [0.0, 0.2, 0.4, 0.6, 0.8]
  params:
    clue-ai:
      {backbone: efficientnet_lite0, epochs: 30, lr: 0.0005, hidden: 256, batch_size: 4, projection: auto,
       trunk: eager, pooling: avg, frame_reference: first, stream_dropout: 0.3}
    violet-lstm: {epochs: 40}
    # FINO-Net's defaults are their code's (224 px, 64/128/128 channels, a 1024-unit dense layer, lr 1e-6 for
    # 1000 epochs): far beyond a CPU. Here 48 px inputs, 16/32/32 channels, 128 units, 20 epochs at 2e-3 in
    # batches of 8: one fit on 35 sim-quick episodes + predicting 35 takes about 35 s on one thread
    # (docs/baselines.md gives the measurement and its F1).
    fino-net: {image_size: 48, channels: [16, 32, 32], dense: 128, audio_filters: 32, epochs: 20, lr: 0.002,
               batch_size: 8, class_weight: balanced}
    ipca-hmm: {audio_params: {epochs: 12, lr: 0.001, batch_size: 4}}
  datasets:
    default: {path: sim-quick, simulate: {per_class: 10, seed: 0, width: 320, height: 240}}
standard:
  description: >-
    The paper's resolution on a 2-core CPU: the default 249-episode dataset, 10 seeds, the paper's 80/20
    split (199 training and 50 test episodes a seed: every row of every table pools 10 × 50 = 500 test
    predictions, as the paper's), every spec, the paper's nine noise levels. CLUE-AI trains the quick
    profile's recipe in the paper's batches of 16 (30 epochs of 13 steps at lr 5e-4, a 256-unit LSTM,
    ImageNet EfficientNet-Lite0 features average-pooled and taken relative to the first frame, stream
    dropout 0.3): on two draws of the dataset it scored level with batches of 4 (78.6 against 79.0 F for the
    full model, the draws' mean) at two thirds of the training time (docs/benchmark.md). The baselines keep
    the quick profile's settings. Seeds are fitted one at a time: fitting a configuration's seeds together
    (fit_together) gives the same results but measured 0.92–1.16× as fast on a 2-core CPU (reports/perf/together).
  seeds: 10
  test_size: 0.2
  params:
    clue-ai:
      {backbone: efficientnet_lite0, epochs: 30, lr: 0.0005, hidden: 256, batch_size: 16, projection: auto,
       trunk: eager, pooling: avg, frame_reference: first, stream_dropout: 0.3}
    violet-lstm: {epochs: 40}
    fino-net: {image_size: 48, channels: [16, 32, 32], dense: 128, audio_filters: 32, epochs: 20, lr: 0.002,
               batch_size: 8, class_weight: balanced}
    ipca-hmm: {audio_params: {epochs: 12, lr: 0.001, batch_size: 4}}
  datasets:
    default: {path: sim-paper, simulate: {seed: 0}}
