# The SplatTalk paper's published numbers (Thai et al., ICCV 2025, arXiv 2503.06271): every cell
# of its Tables 1-4, shown beside this run's rows in reports/tables.md and reports/ablations.md,
# always labelled "(paper)". Transcribed from the paper's own (camera-ready) table sources.
# Cells the paper leaves empty are omitted and print as "–".
source: >-
  SplatTalk (Thai et al., ICCV 2025, arXiv 2503.06271), Tables 1-4 as published in the
  camera-ready paper
table1:  # ScanQA val (CIDEr, METEOR, ROUGE, EM@1, EM@1-R) and SQA3D test (EM@1, EM@1-R)
  note: >-
    Paper rows in the paper's order, each with its group and scene input (PC point cloud,
    I images). SplatTalk is zero-shot; -ScanQA-FT and -3DVQA-FT are SplatTalk with a LoRA
    fine-tuned on ScanQA train or on ScanQA + SQA3D train; LLaVA-OV is the 2D baseline on
    multi-view images. The paper does not name its EM@1 / EM@1-R implementation; this run's
    numbers use the protocol named above.
  rows:
    - label: ScanQA
      group: Specialist (PC)
      scanqa: {CIDEr: 64.9, METEOR: 13.1, ROUGE_L: 33.1, EM@1: 21.1}
      sqa3d: {EM@1: 47.2}
    - label: ScanRefer+MCan
      group: Specialist (PC)
      scanqa: {CIDEr: 55.4, METEOR: 11.5, ROUGE_L: 30.0, EM@1: 18.6}
    - label: 3D-VisTA
      group: Specialist (PC)
      scanqa: {CIDEr: 69.6, METEOR: 13.9, ROUGE_L: 35.7, EM@1: 22.4}
      sqa3d: {EM@1: 48.5}
    - label: SQA3D
      group: Specialist (PC)
      sqa3d: {EM@1: 46.6}
    - label: Chat-Scene
      group: Generalist 3D LMM (PC+I)
      scanqa: {CIDEr: 87.7, METEOR: 18.0, ROUGE_L: 41.6, EM@1: 21.6}
      sqa3d: {EM@1: 54.6, EM@1-R: 57.5}
    - label: Scene-LLM
      group: Generalist 3D LMM (PC+I)
      scanqa: {CIDEr: 80.0, METEOR: 15.8, ROUGE_L: 35.9}
      sqa3d: {EM@1: 53.6}
    - label: Grounded 3D-LLM
      group: Generalist 3D LMM (PC)
      scanqa: {CIDEr: 72.7}
    - label: Chat-3D-v2
      group: Generalist 3D LMM (PC)
      scanqa: {CIDEr: 77.1, METEOR: 16.1, ROUGE_L: 40.1}
      sqa3d: {EM@1: 54.7}
    - label: 3D-LLM
      group: Finetuned 3D LMM (PC+I)
      scanqa: {CIDEr: 69.4, METEOR: 14.5, ROUGE_L: 35.7, EM@1: 20.5}
    - label: LEO
      group: Finetuned 3D LMM (PC+I)
      scanqa: {CIDEr: 101.4, METEOR: 20.0, ROUGE_L: 49.2, EM@1: 24.5, EM@1-R: 47.6}
      sqa3d: {EM@1: 50.0, EM@1-R: 52.4}
    - label: Scene-LLM
      group: Finetuned 3D LMM (PC+I)
      scanqa: {CIDEr: 80.0, METEOR: 16.6, ROUGE_L: 40.0, EM@1: 27.2}
      sqa3d: {EM@1: 54.2}
    - label: LL3DA
      group: Finetuned 3D LMM (PC)
      scanqa: {CIDEr: 76.8, METEOR: 15.9, ROUGE_L: 37.3}
    - label: Chat-3D
      group: Finetuned 3D LMM (PC)
      scanqa: {CIDEr: 53.2, METEOR: 11.9, ROUGE_L: 28.5}
    - label: VideoChat2
      group: 2D LMM (I)
      scanqa: {CIDEr: 49.2, METEOR: 9.5, ROUGE_L: 28.2, EM@1: 19.2}
      sqa3d: {EM@1: 37.3}
    - label: GPT-4V
      group: 2D LMM (I)
      scanqa: {CIDEr: 59.6, METEOR: 13.5, ROUGE_L: 33.4}
    - label: Claude
      group: 2D LMM (I)
      scanqa: {CIDEr: 57.7, METEOR: 10.0, ROUGE_L: 29.3}
    - label: LLaVA-NeXT-Video
      group: 2D LMM (I)
      scanqa: {CIDEr: 46.2, METEOR: 9.1, ROUGE_L: 27.8}
      sqa3d: {EM@1: 34.2}
    - label: LLaVA-OV
      group: 2D LMM (I)
      scanqa: {CIDEr: 50.0, METEOR: 13.0, ROUGE_L: 29.4, EM@1: 15.6, EM@1-R: 32.5}
      sqa3d: {EM@1: 25.4, EM@1-R: 35.8}
    - label: SplatTalk (zero-shot)
      group: 2D LMM (I)
      scanqa: {CIDEr: 61.7, METEOR: 14.2, ROUGE_L: 32.7, EM@1: 17.1, EM@1-R: 32.2}
      sqa3d: {EM@1: 26.1, EM@1-R: 41.3}
    - label: SplatTalk-ScanQA-FT
      group: 2D LMM (I)
      scanqa: {CIDEr: 77.1, METEOR: 15.4, ROUGE_L: 38.7, EM@1: 22.3, EM@1-R: 38.3}
      sqa3d: {EM@1: 42.0, EM@1-R: 44.7}
    - label: SplatTalk-3DVQA-FT
      group: 2D LMM (I)
      scanqa: {CIDEr: 77.5, METEOR: 15.6, ROUGE_L: 38.5, EM@1: 22.4, EM@1-R: 38.3}
      sqa3d: {EM@1: 47.6, EM@1-R: 49.4}
table2:  # MSR3D (MSQA, ScanNet split), by merged question type
  note: >-
    Every paper row is zero-shot on MSR3D with the situation given as text; -ScanQA-FT and
    -3DVQA-FT were fine-tuned on other data. The metric is MSR3D's LLM-Match; this run's is
    (mark - 1) x 25 averaged per merged column, with the judge named in
    reports/metrics/msqa.json.
  rows:
    - label: LEO
      group: PC
      msqa: {LLM-Match: {Counting: 0.80, Existence: 15.5, Attributes: 11.8, Spatial: 7.3, Navigation: 2.3, Others: 15.3, Overall: 7.8}}
    - label: LLaVA-OV
      group: I
      msqa: {LLM-Match: {Counting: 18.6, Existence: 31.2, Attributes: 24.8, Spatial: 19.5, Navigation: 16.7, Others: 36.3, Overall: 24.0}}
    - label: SplatTalk (zero-shot)
      group: I
      msqa: {LLM-Match: {Counting: 19.6, Existence: 60.3, Attributes: 44.0, Spatial: 35.8, Navigation: 35.5, Others: 61.8, Overall: 41.8}}
    - label: SplatTalk-ScanQA-FT
      group: I
      msqa: {LLM-Match: {Counting: 28.9, Existence: 66.0, Attributes: 43.2, Spatial: 28.3, Navigation: 33.8, Others: 60.0, Overall: 41.5}}
    - label: SplatTalk-3DVQA-FT
      group: I
      msqa: {LLM-Match: {Counting: 24.3, Existence: 57.0, Attributes: 36.1, Spatial: 7.8, Navigation: 16.4, Others: 35.0, Overall: 26.5}}
token_count:  # Table 4: visual input length, entropy sampling, zero-shot
  note: >-
    Paper Table 4 scores MSR3D by EM@1 / EM@1-R there (against the first answer), not by
    LLM-Match.
  rows:
    - blocks: 1
      scanqa: {EM@1: 16.2, EM@1-R: 30.7}
      sqa3d: {EM@1: 25.8, EM@1-R: 38.0}
      msqa: {EM@1: 7.9, EM@1-R: 17.7}
    - blocks: 44
      scanqa: {EM@1: 17.1, EM@1-R: 32.2}
      sqa3d: {EM@1: 26.1, EM@1-R: 41.3}
      msqa: {EM@1: 14.1, EM@1-R: 23.3}
sampler:  # Table 3: sampling strategies, ScanQA val, SplatTalk zero-shot
  note: >-
    Paper Table 3 is printed as published, in its own columns: EM@1, "METEOR", "ROUGE",
    "SPICE" and Avg (the mean of the four). Its column labels look shifted: the Entropy row is
    the model of Table 1, whose ScanQA scores there are CIDEr 61.7, METEOR 14.2, ROUGE 32.7,
    EM@1 17.1, so the column printed "ROUGE" holds CIDEr and the one printed "SPICE" holds
    METEOR; what the column printed "METEOR" holds is not stated (SPICE is a plausible
    reading). Compare this run's rows with the paper's by these caveats, not by the labels.
  columns:  # the paper's printed columns: [dataset, key, header]
    - [scanqa, EM@1, EM@1]
    - [scanqa, METEOR, '"METEOR"']
    - [scanqa, ROUGE_L, '"ROUGE"']
    - [scanqa, SPICE, '"SPICE"']
    - [table3, Avg, Avg]
  rows:
    - label: Random
      scanqa: {EM@1: 17.0, METEOR: 13.8, ROUGE_L: 62.1, SPICE: 14.0}
      table3: {Avg: 26.73}
    - label: Point Density
      scanqa: {EM@1: 16.2, METEOR: 14.0, ROUGE_L: 59.7, SPICE: 14.1}
      table3: {Avg: 26.00}
    - label: FPS
      scanqa: {EM@1: 17.7, METEOR: 13.8, ROUGE_L: 62.0, SPICE: 13.6}
      table3: {Avg: 26.78}
    - label: Entropy
      scanqa: {EM@1: 17.1, METEOR: 14.6, ROUGE_L: 61.7, SPICE: 14.2}
      table3: {Avg: 26.90}
