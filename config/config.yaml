# animepipe demo configuration. Every key is checked against data_schemas/config.schema.yaml
# when the workflow starts; defaults for missing keys come from that schema.

seed: 2005                 # one seed for every random step (simulation, ICA, K-means, SVM)
results: results           # output folder (relative to the project root)
logs: logs                 # rule logs
benchmarks: benchmarks     # per-rule timings (snakemake benchmark files)

capture:
  source: simulate         # simulate: make the demo session; folder: use captures in `folder`
  preset: demo             # simulator size: tiny (tests), demo (make demo), paper (benchmarks)
  folder: null             # with source: folder, a folder holding sessions.tsv, {utt}.c3d, {utt}.wav
  articulation: hand       # simulator articulation: hand (hand-set targets) | calibrated (fitted on real faces, issue 23)
  speaker_variety: false   # calibrated: 8 simulated speakers drawn from the real spread (false: one speaker)

markers:
  # Motion groups by marker label: exact labels or fnmatch patterns (paper section 3.2).
  groups:
    head: ["HEAD_*"]
    upper: ["BROW_*", "FORE_*", "LID_*", "CHEEK_*", "NOSE_*"]
    lips: ["LIP_*", "JAW_*", "MOUTH_*", "CHIN_*"]
  max_gap_share: 0.7         # a marker missing in more of the frames rejects the capture

clean:
  # Ingest checks (issue 3): a capture that fails one is rejected with one line naming the file.
  frame_rate: 120            # the session's marker rate, Hz (null: any)
  max_av_mismatch_s: 0.1     # audio may be this much longer or shorter than the motion
  # plausibility of the markers (animepipe.capture.plausibility): a face, in millimetres
  min_face_mm: 30.0          # smaller: metres labelled mm, or every marker at one point
  max_face_mm: 600.0         # larger: wrong units or scale
  max_marker_distance_mm: 400.0   # one marker this far from the face's centre: a wrong marker
  max_speed_mm_s: 20000.0    # a frame step faster than this is an impossible jump
  max_jump_share: 0.05       # ... allowed in at most this share of a marker's frames
  silence_dbfs: -55          # audio quieter than this RMS level is "silent"
  max_clipped_share: 0.01    # share of samples at full scale above which audio is "clipped" (rejected)
  warn_clipped_share: 0.001  # ... above which it is a warning (real broadcast speech: up to ~0.3 %)
  min_audio_corr: 0.5        # WAV vs C3D audio channel: lowest cross-correlation that "agrees"
  max_audio_offset_s: 0.5    # search range of that cross-correlation
  sync_audio: true           # shift the WAV onto the C3D clock by the measured offset
  audio_rate: 16000          # output audio rate, Hz (paper: 16 kHz)
  # Cleaning (paper section 3.2, automated)
  spline_max_gap_s: 0.05     # gaps up to this long: cubic smoothing spline; longer: low-rank reconstruction
  spline_context: 12         # visible frames each side that the spline fits
  local_predictors: 10       # markers that move with a gap's marker, its low-rank regression's inputs
  max_gap_s: 1.0             # longer gaps are still filled, but counted in the QC row
  lowrank_noise_factor: 4.0  # whole-take PPCA fallback: rank = components above this x the noise edge
  lowrank_max_rank: 30
  ramp_frames: 0             # fallback: frames each side that tie a reconstruction to the data (0: none)
  lowpass_hz: 12.0           # zero-phase Butterworth cut-off for the markers in head coordinates, Hz
  head_lowpass_hz: 0         # and for the rigid head motion, Hz (0: none; its fast part is real)
  head_refine_iterations: 1  # re-estimate the head motion's fast part from every marker
  spike_min_mm: 3.0          # a spike jumps at least this far away and back
  spike_sigma: 3.0           # and this many robust standard deviations of the marker's steps
  swap_min_flip_mm: 1.5      # a swapped pair's vector points backwards by at least this
align:
  # Phoneme segmentation (paper 4.1). pocketsphinx: forced alignment of each transcript
  # (CMU dictionary + espeak-ng for missing words); textgrid: import
  # {textgrid_dir}/{utt}.TextGrid made elsewhere (e.g. Montreal Forced Aligner).
  source: pocketsphinx
  textgrid_dir: null
  time_offset_ms: 10.0         # decoder frame time -> acoustic time (half a window)
  remove_noise: false          # pocketsphinx noise subtraction: worse on both clean references; try on noisy audio
  max_speech_in_pause_ms: 1000 # voiced speech hidden in one pause => transcript mismatch (0: off)
  sub_frame_shifts: 2          # phone passes half a frame apart, times averaged (1: one pass)
  refine_pauses: true          # speech/pause edges to the steepest level change within 30 ms (not before stops)
  pause_margin_db: 10          # ... then to the edge of the rise/decay: level within 10 dB of the pause's (null: off)
  min_hidden_pause_ms: 100     # quiet run this long across a word boundary without a pause => realign with one
  refine_landmarks: true       # vowel-nasal, nasal-stop, plosive-fricative boundaries to their band-energy landmark (30 ms)
  recognizer: words            # no transcript: recognise words (en-us LM + CMU dict), align them; phones: phone loop only
prosody:
  # RASTA-PLP trajectories (paper 4.1), sampled at the cleaned track's frame rate.
  n_coeffs: 9                  # the paper: the first nine parameters (c0..c8)
  model_order: 12
  rasta: true
decompose:
  variance: 0.95           # PCA keeps 95% of each group's variance (paper 4.1), then FastICA
  max_ica_iter: 1000
  max_ica_frames: 200000   # FastICA sample (even stride over all training frames)
  head_ica: false          # head: the 6 pose parameters (rotation vector, translation) as they are
graph:
  min_candidates: 10       # prefer the wanted emotion's nodes when at least this many exist
synthesis:
  search:                  # graph search (paper 4.2, equation 2)
    method: exact          # exact: dynamic programming (global optimum); windowed: the paper's
    lookahead: 4           # phones per window of the windowed search (paper: 3-6)
    weights: [100, 1, 0.01]  # jump count, jump cost, audio cost
    # Extensions beyond equation 2 (animepipe.synthesis.search docstring); chosen by leave-one-sentence-out
    # synthesis of the training utterances, never on the held-out ones:
    jump_metric: ica       # ica (paper) | marker (RMS lip-marker mm): marker was worse in that test
    duration_weight: 0.0   # + w |log(node/phone frames)|: worse in that test (better on held-out), off
    silence_weight: 50.0   # + w when a silence node's position (initial/final/inner) differs: better
    emotion_weight: 30.0   # + w per node of another emotion (with cross_emotion; 0: no preference): better
    context_weight: 0.0    # + w per neighbour phone differing from the input's (coarticulation): worse, off
    context_width: 1       # neighbours each side compared by the context term
    context_viseme_cost: 0.5  # a neighbour of the same viseme class costs this share of a mismatch
    rank: marginal         # order of the averaged alternatives: marginal (best path through) | unary | disjoint
  # post-processing (paper 4.3) and the held-out regression (animepipe.synthesis.synthesize / evaluate)
  warp: linear             # dtw (paper 4.3: DTW on prosody curves) or linear (uniform): linear was better
  blend: true              # join jump matches (transition example, else extension + cross-blend)
  blend_window_s: 0.075    # cross-blend 75 ms each side of a joint; null = both whole segments (paper)
  examples: true           # use a connected pair with the same two phones as the transition example
  # Extensions chosen by leave-one-sentence-out synthesis of the 120 training utterances (lip RMSE
  # 1.310 mm with the settings above alone -> 1.217 with average_n 3 -> 1.054 with all three):
  cross_emotion: true      # candidates of every emotion, moved to the wanted one's mean/spread (false: paper)
  cross_emotion_groups: [lips]  # from that search; upper face and head from the wanted emotion's own nodes
  average_n: 5             # mean of the 5 lowest-min-marginal node sequences (1: the single path, paper)
  average_temperature: null  # null: equal weights; T: exp(-(min-marginal - path cost) / T)
  average_groups: [lips]   # averaged groups; upper face and head follow the path (keeps their dynamics)
  smooth: true             # low-pass with the cut-offs learned from the database
  smoothing:
    energy: 0.99           # per independent component: the frequency below which 99% of its energy lies
    order: 4               # Butterworth order (run forwards and backwards: zero phase)
    min_cutoff_hz: 1.0     # floor of the learned cut-offs
    passband_gain: 0.95    # filter gain at the cut-off (the cut-off is the top of the kept band)
  min_gap_s: 0.02          # a gap between phonemes longer than this becomes silence
  prosody_norm: none       # utterance: clip prosody standardised, moved to the database's mean/spread (real speech; issue 23)
  refine:                  # extension (animepipe.synthesis.refine): learned correction of the synthesized lips
    enabled: true          # R/models/refiner.npz from leave-one-sentence-out synthesis of the training takes
    synth_context_s: 0.1   # ridge inputs: synthesized lip components +-0.1 s (every 1/30 s),
    synth_step_s: 0.0333
    viseme_context_s: 0.2  # viseme labels +-0.2 s (every 25 ms), phone labels +-0.1 s (every 50 ms),
    viseme_step_s: 0.025
    phone_context_s: 0.1
    phone_step_s: 0.05     # the emotion and viseme x emotion
    audio_context_s: [null, 0.2]  # audio features: none, or +-0.2 s (every 1/30 s); the CV picks
    audio_step_s: 0.0333
    audio_features: rasta_mfcc  # RASTA-PLP + 13 MFCCs (rasta: RASTA-PLP only); better on real speech (bench lipsync)
    audio_norm: utterance  # each audio column standardised over the clip (none: as they are)
    alphas: [10, 100, 300, 1000, 3000, 10000, 30000, 100000]  # ridge penalty: 5-fold CV over the training sentences
    n_folds: 5
  baselines:
    ridge: {context: 24, stride: 4, alphas: [1, 10, 100, 1000], n_folds: 5}  # frames of context each side
  evaluate:
    mouth: null            # [marker, marker] of the mouth opening; null: the pair that varies most
emotion_map:               # paper section 5: ICA style/content split + RBF maps between emotions
  variance: 0.999          # PCA share of face-motion variance kept before FastICA
  max_components: 20       # upper bound on independent components (sensor noise would fill more)
  threshold: 0.05          # split criterion (emotion-driven level shift / within-emotion variance) for style
  use_variance: false      # also count the change of spread (gain, blink rate) in the criterion
  n_emotion: null          # or a fixed number of emotion components (largest criteria)
  n_centres: 250           # K-means centres per map (paper: 250)
  # width_scale, ridge, keep_residual: chosen by 3-fold cross-validation over the train sentences
  # of the cleaned demo tracks (animepipe bench emotion-map reports it), not on held-out figures
  width_scale: 16.0        # RBF width = this x distance between the two closest centres (paper: 1)
  ridge: 1.0               # added to the kernel matrix's diagonal (paper: 0, exact interpolation)
  linear: offset           # term under the RBFs: none (eq. 7) | offset | diagonal | full (beyond the paper)
  clip: true               # evaluate the change at inputs clipped to the training range (beyond the paper)
  keep_residual: false     # false: rebuild the face from the ICA components (drops noise outside them)
  blend_s: 0.3             # blend at each change of wanted emotion within a motion, s
classify:
  # The pipeline's classifier (classify-fit) is the paper's: mean, variance, RMS and the first
  # 500 real-cepstrum coefficients, scaled to [-1, 1], linear C-SVC, Platt-calibrated probabilities.
  kernel: linear
  features: paper
  n_cepstrum: 500
  C: 1.0
  gamma: scale
  table1:                  # paper Table I: both kernels x these cepstrum sizes
    n_cepstrum: [50, 100, 500, 1000]
    kernels: [linear, rbf]
  best:                    # for real multi-speaker speech (bench classify, best_ figures)
    kernel: rbf
    features: best         # log-mel / MFCC / pitch / energy statistics + MFCC Fisher vector
    speaker_norm: true
    C_grid: [1.0, 10.0, 100.0]
    gamma_grid: [0.5, 1.0, 2.0]   # multiples of gamma "scale"
    n_components: 16
    fisher_weight: 0.25    # Fisher-vector columns x 0.25 after scaling: the statistics keep their say
render:
  # Paper section 7: markers bound to a face mesh at rest, region-wise RBF mapping, headless
  # OpenGL (moderngl + EGL). Every key and its default: data_schemas/config.schema.yaml.
  head: ict                # ict: the ICT-FaceKit head shipped with animepipe (solved blendshape weights,
                           # mouth cavity, teeth, tongue, eyes); procedural: the demo face R/capture/face/face.obj
  mesh: null               # user face OBJ (overrides head)
  binding: null            # its marker binding JSON (markers -> vertices, vertex regions)
  rest: null               # one-frame track of marker rest positions; null: the demo face's rest.h5
  fps: 30                  # video frame rate; the 120 Hz motion is resampled
  heldout_clips: 2         # held-out takes rendered (besides every batch clip)
  width: 640
  height: 480
  formats: [png, exr]      # frames: 8-bit sRGB PNG and linear half-float EXR
  exr_compression: rle     # rle: ~8 ms a frame here; zip: ~40% smaller files, ~14 ms
  threads: 2               # frame writer threads
  rbf: {kernel: linear, blend_mm: 10, falloff_mm: [30, 80]}  # region blend half-width; motion fades far from markers
  shading: gouraud         # or phong (per pixel, slower on a CPU)
  camera: {fov_deg: 22, azimuth_deg: 15, elevation_deg: 5, forward: [0, 0, 1], up: [0, 1, 0]}
  video: {crf: 20, preset: veryfast}
  contact: {columns: 6, rows: 4, width: 200}
export:
  # Blendshape weights for animation tools (not in the paper): ARKit-52 on the ICT-FaceKit rig
  # (Live Link Face CSV + glTF with morph targets), or PCA-mode shapes of the demo face.
  rig: auto                # ict: the ICT-FaceKit head (rig_dir, else the one shipped with animepipe); pca: demo-face PCA shapes
  rig_dir: null            # an ICT-FaceKit folder; null: animepipe/render/data/ict_head.npz (the same head, float16 shapes)
  fps: 60                  # Live Link Face rate
  smoothness: 1.0          # temporal smoothness of the bounded least-squares solve
  rigid_groups: [head]     # markers fixed to the skull: no shape moves them (head coordinates)
  calibrate_mm: 5.0        # ict rig: markers may move this far (rig mm) to fit the training motion (0: off)
  pca_modes: 6             # pca rig: shapes per group = 2 x modes + 1
video:
  # Motion capture from talking-face video (animepipe track-video / video-corpus): MediaPipe face
  # mesh (0.10.14, `pip install -e '.[video]'`) -> 97 virtual markers named as the simulator's.
  clips: null              # folder of clips (+ transcripts) for workflow/rules/video.smk; null: off
  rate: 120                # marker rate written to the C3D, Hz (the session's; null: the video's)
  audio_rate: 48000        # C3D analog channel and WAV rate, Hz (a whole multiple of `rate`)
  interocular_mm: 63.0     # eye-centre distance that scales each clip to mm
  normalise_speakers: true # one shared rest face and face size for every speaker
  rest_quantile: 0.15      # a speaker's rest pose: median of this share of frames, mouth most closed
  heldout_every: 5         # every 5th clip (sorted by path) is held out (0: none)
  default_emotion: neutral # clips without an emotion code (GRID, LRS2)
  emotions: {ANG: angry, DIS: frustrated, FEA: frustrated, HAP: happy, NEU: neutral, SAD: sad}  # CREMA-D codes; null skips
  min_detection_confidence: 0.5
  min_tracking_confidence: 0.5
  bridge_margin_s: 0.1     # database: frames with no face (+ this margin, ~ the 12 Hz clean low-pass) bridged linearly
  normalise_articulation: true  # database: each training speaker's expression scaled to the median speaker's lip amplitude
                                # (bench video; workflow: with a capture's video.tsv, R/tracks_db)
  # bench video: synthesis settings (overrides of `synthesis`) chosen per clip by cross-validation
  # among the other clips (9 groups; a database per pair of groups; best inner mouth-opening r)
  select: [{average_n: 1}, {average_n: 2}, {average_n: 4}, {average_n: 8}, {average_n: 16}]
  select_groups: 9
batch:
  sheet: null              # TSV: clip, audio[, transcript, emotion, intensity, spans]; null: the demo clips
  chunk_clips: 0           # 0: a synthesis job per clip; N: a job per N clips (one process, the database opened once)
regression:
  reference: null          # null: config/reference/{preset}.tsv (metric, reference, tolerance, better)
