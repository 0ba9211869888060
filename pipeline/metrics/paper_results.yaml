# The SplatTalk paper's published numbers (Thai et al., ICCV 2025, arXiv 2503.06271), shown
# beside this run's rows in reports/tables.md and reports/ablations.md, always labelled "(paper)".
# Provenance: transcribed from the ICCV camera-ready PDF (Tables 1, 2 and 4) by public reading
# notes; the primary tables could not be read in this offline environment. Check them against
# the PDF before quoting. Cells the paper leaves empty, or that could not be found, are omitted
# and print as "–".
source: >-
  SplatTalk (Thai et al., ICCV 2025; Tables 1, 2, 4 as transcribed by public reading notes of the
  camera-ready PDF, not re-checked against the PDF here)
table1:  # ScanQA val (CIDEr, METEOR, ROUGE, EM@1, EM@1-R) and SQA3D test (EM@1, EM@1-R)
  note: >-
    Paper rows: LLaVA-OV is the 2D baseline on multi-view images; -ScanQA-FT and -3DVQA-FT are
    SplatTalk with LoRA fine-tuning on ScanQA or on the 3D-VQA mixture. The SplatTalk zero-shot
    SQA3D cells were not found in the transcription. The paper does not name its EM@1 / EM@1-R
    implementation; this run's numbers use the protocol named above.
  rows:
    - label: LLaVA-OV
      scanqa: {CIDEr: 50.0, METEOR: 13.0, ROUGE_L: 29.4, EM@1: 15.6, EM@1-R: 32.5}
      sqa3d: {EM@1: 25.4, EM@1-R: 35.8}
    - label: SplatTalk (zero-shot)
      scanqa: {CIDEr: 61.7, METEOR: 14.2, ROUGE_L: 32.7, EM@1: 17.1, EM@1-R: 32.2}
    - label: SplatTalk-ScanQA-FT
      scanqa: {CIDEr: 77.1, METEOR: 15.4, ROUGE_L: 38.7, EM@1: 22.3, EM@1-R: 38.3}
      sqa3d: {EM@1: 42.0, EM@1-R: 44.7}
    - label: SplatTalk-3DVQA-FT
      scanqa: {CIDEr: 77.5, METEOR: 15.6, ROUGE_L: 38.5, EM@1: 22.4, EM@1-R: 38.3}
      sqa3d: {EM@1: 47.6, EM@1-R: 49.4}
table2:  # MSR3D (MSQA), zero-shot, by merged question type
  note: >-
    Paper rows are zero-shot except -ScanQA-FT. The transcription does not name the metric of
    Table 2; this run reports MSR3D's LLM-Match, (mark - 1) x 25 averaged per merged column,
    with the judge named in reports/metrics/msqa.json.
  rows:
    - label: LLaVA-OV
      msqa: {LLM-Match: {Counting: 18.6, Existence: 31.2, Attributes: 24.8, Spatial: 19.5, Navigation: 16.7, Others: 36.3, Overall: 24.0}}
    - label: SplatTalk (zero-shot)
      msqa: {LLM-Match: {Counting: 19.6, Existence: 60.3, Attributes: 44.0, Spatial: 35.8, Navigation: 35.5, Others: 61.8, Overall: 41.8}}
    - label: SplatTalk-ScanQA-FT
      msqa: {LLM-Match: {Counting: 28.9, Existence: 66.0, Attributes: 43.2, Spatial: 28.3, Navigation: 33.8, Others: 60.0, Overall: 41.5}}
token_count:  # Table 4: entropy sampling with 1 or 44 blocks of 729 tokens (zero-shot)
  note: >-
    Paper Table 4 scores MSR3D by EM@1 there (not LLM-Match); its SQA3D cells were not found.
  rows:
    - blocks: 1
      scanqa: {EM@1: 16.2, EM@1-R: 30.7}
      msqa: {EM@1: 7.9}
    - blocks: 44
      scanqa: {EM@1: 17.1, EM@1-R: 32.2}
      msqa: {EM@1: 14.1}
sampler:  # Table 3: the transcription has its rows (random, density, FPS, entropy) but no cells
  note: >-
    Paper Table 3 compares random, point-density, FPS and entropy sampling; its cells were not
    found in the transcription, only the finding that entropy sampling scores best.
  rows: []
