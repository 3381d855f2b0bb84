# animepipe demo configuration. Every key is checked against data_schemas/config.schema.yaml
# when the workflow starts; defaults for missing keys come from that schema.

seed: 2005                 # one seed for every random step (simulation, ICA, K-means, SVM)
results: results           # output folder (relative to the project root)

capture:
  source: simulate         # simulate: make the demo session; folder: use captures in `folder`
  preset: demo             # simulator size: tiny (tests), demo (make demo), paper (benchmarks)
  folder: null             # with source: folder, a folder holding sessions.tsv, {utt}.c3d, {utt}.wav

markers:
  # Motion groups by marker label: exact labels or fnmatch patterns (paper section 3.2).
  groups:
    head: ["HEAD_*"]
    upper: ["BROW_*", "FORE_*", "LID_*", "CHEEK_*", "NOSE_*"]
    lips: ["LIP_*", "JAW_*", "MOUTH_*", "CHIN_*"]

clean: {}
align: {}
prosody: {}
decompose: {}
graph: {}
synthesis: {}
emotion_map: {}
classify: {}
render: {}
export: {}
batch: {}
regression: {}
