# The CLUE-AI paper's own numbers (Altan & Sariel), transcribed from its tables and text, so
# every rendered table prints them beside ours. Scores are percentages, mean and std over ten
# seeds on the paper's 249 Baxter episodes; times are seconds on an NVIDIA Quadro P6000.
source: shared/paper/clue-ai-paper.tex

tables:
  feature_extraction:   # Table "Performance evaluation of different feature extraction methods"
    columns: [precision, recall, f1]
    rows:
      ResNet18 w/ AP:   {precision: [89.32, 2.17], recall: [87.60, 2.39], f1: [87.16, 2.75]}
      ResNet18 w/o AP:  {precision: [92.65, 2.54], recall: [91.52, 2.82], f1: [91.43, 2.85]}
      ResNet101 w/ AP:  {precision: [89.63, 4.50], recall: [88.04, 4.48], f1: [87.76, 4.49]}
      ResNet101 w/o AP: {precision: [91.86, 3.80], recall: [90.43, 4.03], f1: [90.33, 4.15]}
      AlexNet:          {precision: [94.63, 2.57], recall: [93.91, 2.71], f1: [93.88, 2.76]}
      VGG16:            {precision: [94.90, 2.23], recall: [94.34, 2.21], f1: [94.34, 2.26]}
  time_elapsed:         # Table "Time elapsed (sec) during training and testing"
    columns: [train_seconds_per_epoch, test_seconds]  # the text: train time is for one epoch
    rows:
      ResNet18 w/ AP:   {train_seconds_per_epoch: [7.43, 0.05], test_seconds: [0.33, 0.01]}
      ResNet18 w/o AP:  {train_seconds_per_epoch: [10.39, 0.04], test_seconds: [1.12, 0.01]}
      ResNet101 w/ AP:  {train_seconds_per_epoch: [11.35, 0.07], test_seconds: [1.22, 0.03]}
      ResNet101 w/o AP: {train_seconds_per_epoch: [18.89, 0.08], test_seconds: [2.38, 0.04]}
      AlexNet:          {train_seconds_per_epoch: [7.12, 0.05], test_seconds: [0.21, 0.01]}
      VGG16:            {train_seconds_per_epoch: [11.77, 0.07], test_seconds: [1.20, 0.03]}
  comparative:          # Table "Comparative performance analysis of different methods"
    columns: [precision, recall, f1]
    rows:
      HMM:              {precision: [74.05, 4.31], recall: [71.63, 5.73], f1: [70.75, 6.08]}
      Violet-LSTM:      {precision: [96.20, 3.77], recall: [89.32, 6.82], f1: [92.14, 5.99]}
      CLUE-AI w/ RNN:   {precision: [93.51, 3.83], recall: [92.39, 4.48], f1: [92.34, 4.51]}
      CLUE-AI w/ LSTM:  {precision: [94.90, 2.23], recall: [94.34, 2.21], f1: [94.34, 2.26]}
  modality_attention:   # Table "Sensory modality and attention analysis"
    columns: [precision, recall, f1]
    rows:
      p:                {precision: [52.40, 9.72], recall: [54.78, 8.68], f1: [50.52, 9.24]}
      a:                {precision: [82.48, 5.22], recall: [81.73, 4.14], f1: [80.52, 4.95]}
      v + att:          {precision: [89.83, 4.62], recall: [88.91, 4.50], f1: [88.70, 4.69]}
      v + p + att:      {precision: [90.24, 3.91], recall: [88.91, 3.82], f1: [88.72, 4.83]}
      v + a + att:      {precision: [94.23, 3.09], recall: [93.47, 3.36], f1: [93.51, 3.29]}
      v + a + p:        {precision: [93.55, 2.44], recall: [92.33, 2.88], f1: [92.33, 2.90]}
      v + a + p + att:  {precision: [94.90, 2.23], recall: [94.34, 2.21], f1: [94.34, 2.26]}

figures:
  noise:                # Figure "Performance analysis on noisy data": only described in the text
    note: >-
      F-score is highest without noise, drops faster from p = 0.3 with growing std, and is
      slightly above 30% at p = 0.8. The bar heights are not given numerically.
    points: {"0.8": {f1: [30.0, null]}}
  audio_kernels:        # Figure "different kernels": only described in the text
    note: Square kernels improve every metric over rectangular (16,4)/(16,5) kernels, the F-score by about 4 points.
  confusion_matrices:
    note: >-
      AlexNet and VGG16 are most accurate (lowest per-class score 0.85, SAFE); ResNet18/101 confuse
      SAFE with LOC and LOC with DIS.
  gradcam:
    note: For an FCA case the map focuses on where the fallen object lands rather than on the container.
