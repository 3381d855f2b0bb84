$schema: "https://json-schema.org/draft/2020-12/schema"
title: animepipe workflow configuration
description: >
  The config of the Snakemake workflow (config/config.yaml). Each stage owns one section;
  defaults given here fill keys the file leaves out.
type: object
additionalProperties: false
properties:
  seed:
    type: integer
    minimum: 0
    default: 2005
    description: seed of every random step
  results:
    type: string
    default: results
    description: output folder, relative to the project root
  logs:
    type: string
    default: logs
    description: folder of the rules' log files
  benchmarks:
    type: string
    default: benchmarks
    description: folder of the rules' benchmark (timing) files
  capture:
    type: object
    additionalProperties: false
    default: {}
    properties:
      source: {type: string, enum: [simulate, folder], default: simulate}
      preset: {type: string, enum: [tiny, demo, paper], default: demo}
      folder: {type: [string, "null"], default: null}
      articulation: {type: string, enum: [hand, calibrated], default: hand, description: "simulator articulation: hand-set targets, or the table fitted on tracked real faces (capture/simulate/data/articulation.json)"}
      speaker_variety: {type: boolean, default: false, description: "calibrated: utterances said by 8 simulated speakers drawn from the real tracks' spread of amplitude, rate and asymmetry (bench lipsync: worse for the database than one speaker)"}
  markers:
    type: object
    default: {}
    properties:
      groups:
        type: object
        required: [head, upper, lips]
        additionalProperties: false
        # the simulator's and the video tracker's labels (config/config.yaml spells the same)
        default:
          head: ["HEAD_*"]
          upper: ["BROW_*", "FORE_*", "LID_*", "CHEEK_*", "NOSE_*"]
          lips: ["LIP_*", "JAW_*", "MOUTH_*", "CHIN_*"]
        properties:
          head: {type: array, items: {type: string}, minItems: 1}
          upper: {type: array, items: {type: string}, minItems: 1}
          lips: {type: array, items: {type: string}, minItems: 1}
      max_gap_share: {type: number, minimum: 0, maximum: 1, default: 0.7, description: a marker missing in more of the frames rejects the capture}
  clean:
    type: object
    additionalProperties: false
    default: {}
    description: ingest checks and cleaning of raw captures (animepipe.capture.ingest, animepipe.capture.clean)
    properties:
      frame_rate: {type: [number, "null"], exclusiveMinimum: 0, default: 120, description: "the session's marker rate, Hz; null accepts any"}
      max_av_mismatch_s: {type: number, minimum: 0, default: 0.1, description: audio vs motion duration tolerance, s}
      silence_dbfs: {type: number, maximum: 0, default: -55, description: RMS level below which audio is silent, dBFS}
      clip_level: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.999, description: magnitude counted as full scale}
      max_clipped_share: {type: number, minimum: 0, maximum: 1, default: 0.01, description: share of full-scale samples above which audio is clipped (rejected)}
      warn_clipped_share: {type: number, minimum: 0, maximum: 1, default: 0.001, description: share of full-scale samples above which a warning is given}
      min_audio_corr: {type: number, minimum: -1, maximum: 1, default: 0.5, description: lowest WAV vs C3D-audio cross-correlation accepted}
      max_audio_offset_s: {type: number, exclusiveMinimum: 0, default: 0.5, description: lag range searched by the cross-correlation, s}
      sync_audio: {type: boolean, default: true, description: shift the WAV onto the C3D clock by the measured offset}
      audio_rate: {type: integer, minimum: 8000, default: 16000, description: output audio rate, Hz}
      min_face_mm: {type: number, minimum: 0, default: 30.0, description: "smallest plausible face (median bounding-box diagonal of the markers), mm: below, metres labelled mm or all markers at one point"}
      max_face_mm: {type: number, exclusiveMinimum: 0, default: 600.0, description: "largest plausible face, mm: above, wrong units or scale"}
      max_marker_distance_mm: {type: number, exclusiveMinimum: 0, default: 400.0, description: "farthest a marker may lie from the face's centre (median over frames), mm"}
      max_speed_mm_s: {type: number, exclusiveMinimum: 0, default: 20000.0, description: "a marker step faster than this is an impossible jump, mm/s"}
      max_jump_share: {type: number, minimum: 0, maximum: 1, default: 0.05, description: "largest share of a marker's frames with impossible jumps"}
      spline_max_gap_s: {type: number, minimum: 0, default: 0.05, description: gaps up to this long are spline-interpolated, s}
      local_predictors: {type: integer, minimum: 0, default: 10, description: "markers that move with a gap's marker, the inputs of its low-rank regression (0: whole-take PPCA only)"}
      max_gap_s: {type: number, exclusiveMinimum: 0, default: 1.0, description: longer gaps are counted in the QC row, s}
      lowrank_energy: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.999, description: most variance share the low-rank model keeps}
      lowrank_noise_factor: {type: [number, "null"], exclusiveMinimum: 0, default: 4.0, description: "keep components above this x the noise edge; null: energy only"}
      lowrank_max_rank: {type: integer, minimum: 1, default: 30}
      lowrank_iterations: {type: integer, minimum: 1, default: 2, description: rounds of fit and refill (whole-take fallback)}
      lowrank_rigid_modes: {type: boolean, default: true, description: add the six rigid-motion modes to the whole-take model}
      ramp_frames: {type: integer, minimum: 0, default: 0, description: "frames each side that tie a reconstruction to the data (offset ramp); 0: none"}
      spline_context: {type: integer, minimum: 2, default: 12, description: visible frames each side a spline fits}
      lowpass_hz: {type: number, minimum: 0, default: 12.0, description: "zero-phase low-pass cut-off for markers, Hz (0: none)"}
      head_lowpass_hz: {type: number, minimum: 0, default: 0, description: "and for the head motion, Hz (0: none)"}
      head_refine_iterations: {type: integer, minimum: 0, default: 1, description: rounds re-estimating the head motion's fast part from every marker}
      filter_order: {type: integer, minimum: 1, maximum: 8, default: 4}
      spike_min_mm: {type: number, minimum: 0, default: 3.0, description: "a spike jumps at least this far away and back, mm"}
      spike_sigma: {type: number, exclusiveMinimum: 0, default: 3.0, description: and in robust standard deviations of that marker's frame-to-frame steps}
      swap_neighbours: {type: integer, minimum: 1, default: 4, description: nearest markers each marker may swap with}
      swap_min_flip_mm: {type: number, minimum: 0, default: 1.5, description: a swapped pair's vector points backwards by at least this, mm}
      swap_min_frames: {type: integer, minimum: 1, default: 1}
      swap_min_jump_ratio: {type: number, minimum: 0, maximum: 1, default: 0.6, description: how sudden a swap's ends must be (1 = a clean reversal)}
      head_scale_mm: {type: number, exclusiveMinimum: 0, default: 1.0, description: Cauchy scale of the robust head fit, mm}
  align:
    type: object
    default: {}
    additionalProperties: false
    description: phoneme alignment (animepipe.speech.align)
    properties:
      source: {type: string, enum: [pocketsphinx, textgrid], default: pocketsphinx}
      textgrid_dir: {type: [string, "null"], default: null, description: "folder of {utt}.TextGrid (source textgrid)"}
      beam: {type: number, exclusiveMinimum: 0, maximum: 1, default: 1.0e-120}
      wbeam: {type: number, exclusiveMinimum: 0, maximum: 1, default: 1.0e-100}
      pbeam: {type: number, exclusiveMinimum: 0, maximum: 1, default: 1.0e-120}
      retry_beam: {type: number, exclusiveMinimum: 0, maximum: 1, default: 1.0e-200}
      silprob: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.1}
      remove_noise: {type: boolean, default: false, description: "pocketsphinx spectral noise subtraction (off: better on clean speech)"}
      sub_frame_shifts: {type: integer, minimum: 1, maximum: 8, default: 2}
      time_offset_ms: {type: number, minimum: -50, maximum: 50, default: 10.0}
      edge_silence_ms: {type: number, minimum: 0, default: 20.0}
      g2p: {type: string, enum: [espeak], default: espeak}
      max_speech_in_pause_ms: {type: number, minimum: 0, default: 1000.0}
      refine_pauses: {type: boolean, default: true}
      refine_window_ms: {type: number, minimum: 0, maximum: 200, default: 30.0}
      pause_margin_db: {type: [number, "null"], minimum: 0, default: 10.0, description: "pause edges from the steepest level change to where the level is within this many dB of the pause (null: off)"}
      refine_landmarks: {type: boolean, default: true, description: "vowel-nasal, nasal-stop and plosive-fricative boundaries to their band-energy landmark"}
      min_hidden_pause_ms: {type: number, minimum: 0, default: 100.0, description: "quiet run across a word boundary that becomes a pause (0: off)"}
      recognizer: {type: string, enum: [words, phones], default: words, description: "without a transcript: words (en-us language model + CMU dictionary, then forced alignment of the words; phone loop where that fails) or phones (phone loop only)"}
      min_word_confidence: {type: number, minimum: 0, maximum: 1, default: 0.0, description: "word recognition whose mean word posterior is below this falls back to the phone loop (0: never)"}
      language_weight: {type: number, exclusiveMinimum: 0, default: 6.5, description: "word recognition: language model weight (pocketsphinx lw; 4 gave fewer word errors but about the same phone errors at twice the time)"}
      min_phone_rate: {type: number, minimum: 0, default: 4.0, description: "fewer speech phones per second of speech: warning 'transcript does not match the audio' (0: off)"}
      max_phone_ms: {type: number, exclusiveMinimum: 0, default: 700.0, description: "a speech phone longer than this gives the same warning, ms"}
      max_foreign_share: {type: number, minimum: 0, maximum: 1, default: 0.3, description: "a transcript with more than this share of words missing from the CMU dictionary or spelled with non-English letters: warning 'transcript is not English?' (1: off)"}
      word_max_hmms: {type: integer, minimum: -1, default: 3000, description: "word recognition: at most this many HMMs active per frame (pocketsphinx maxhmmpf; -1: no limit)"}
      word_fwdflat: {type: boolean, default: false, description: "word recognition: pocketsphinx's second, flat-lexicon pass"}
      recognized_alignment: {type: string, enum: [realign, decoded], default: realign, description: "recognised words: aligned again like a transcript, or phones aligned within the decoded words (one pass)"}
      recognized_sub_frame_shifts: {type: integer, minimum: 1, maximum: 8, default: 1, description: "sub_frame_shifts of the alignment of recognised words"}
      word_speech_only: {type: boolean, default: true, description: "word recognition decodes only the speech an energy detector finds (leading, trailing and long inner pauses left out, times offset back; a clip where that leaves out less than speech_min_gap_ms is decoded whole); with recognized_alignment realign"}
      speech_threshold_db: {type: number, exclusiveMinimum: 0, default: 25.0, description: "speech detector: 10 ms frames within this many dB of the clip's 95th-percentile level are speech"}
      speech_margin_ms: {type: number, minimum: 0, default: 500.0, description: "speech detector: pause kept on each side of a speech run, ms"}
      speech_min_gap_ms: {type: number, exclusiveMinimum: 0, default: 1000.0, description: "speech detector: a pause longer than this splits the clip into separately decoded runs, ms"}
  prosody:
    type: object
    default: {}
    additionalProperties: false
    description: RASTA-PLP prosody features (animepipe.speech.prosody)
    properties:
      n_coeffs: {type: integer, minimum: 1, maximum: 13, default: 9}
      model_order: {type: integer, minimum: 2, maximum: 20, default: 12}
      n_filters: {type: integer, minimum: 13, maximum: 40, default: 21}
      win_s: {type: number, exclusiveMinimum: 0, maximum: 0.1, default: 0.025}
      hop_s: {type: number, exclusiveMinimum: 0, maximum: 0.05, default: 0.010}
      nfft: {type: integer, minimum: 256, default: 512}
      rasta: {type: boolean, default: true}
      lifter: {type: number, minimum: 0, maximum: 2, default: 0.6}
      sample_rate: {type: integer, enum: [8000, 16000], default: 16000}
  decompose:
    type: object
    default: {}
    additionalProperties: false
    description: motion decomposition, PCA + FastICA per group (animepipe.database.decompose, paper 4.1)
    properties:
      variance: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.95, description: PCA share of each group's variance kept}
      max_ica_iter: {type: integer, minimum: 1, default: 1000, description: FastICA iteration limit}
      ica_tol: {type: number, exclusiveMinimum: 0, default: 1.0e-4, description: FastICA tolerance}
      max_ica_frames: {type: integer, minimum: 100, default: 200000, description: FastICA fits on at most this many frames (even stride); PCA uses all}
      head_ica: {type: boolean, default: false, description: also PCA + ICA the 6 head pose parameters (else they are used as they are)}
  graph:
    type: object
    default: {}
    additionalProperties: false
    description: the Anime Graph (animepipe.database.graph, paper 4.1)
    properties:
      min_candidates: {type: integer, minimum: 1, default: 10, description: "candidates of the wanted emotion are used only if at least this many exist, else all of the phone"}
  synthesis:
    type: object
    default: {}
    additionalProperties: false
    description: lip-sync synthesis and the held-out regression (animepipe.synthesis.synthesize, postprocess, evaluate; paper 4.2-4.3)
    properties:
      search:
        type: object
        default: {}
        additionalProperties: false
        description: graph search (animepipe.synthesis.search, paper 4.2), passed to animepipe.synthesis.search.search
        properties:
          method: {type: string, enum: [exact, windowed], default: exact, description: "exact: DP global optimum; windowed: the paper's branch and bound"}
          lookahead: {type: integer, minimum: 1, maximum: 64, default: 4, description: phones per window of the windowed method (paper 3-6)}
          weights:
            type: array
            items: {type: number, minimum: 0}
            minItems: 3
            maxItems: 3
            default: [100.0, 1.0, 0.01]
            description: "equation 2: weights of jump count, jump cost, audio cost"
          max_candidates: {type: [integer, "null"], minimum: 1, default: null, description: keep only this many lowest-audio-cost candidates per phone}
          group: {type: string, enum: [lips, upper, head], default: lips, description: motion group of the jump cost}
          jump_metric: {type: string, enum: [ica, marker], default: ica, description: "jump cost as RMS over ICA coefficients (paper) or RMS lip-marker distance in mm (extension)"}
          duration_weight: {type: number, minimum: 0, default: 0.0, description: "extension: + w * |log(node frames / phone frames)| per phone (0: off)"}
          silence_weight: {type: number, minimum: 0, default: 0.0, description: "extension: + w when a silence node's position (utterance-initial, final, inner) differs from the input silence's (0: off)"}
          context_weight: {type: number, minimum: 0, default: 0.0, description: "extension: + w per neighbour phone (up to context_width each side) of the candidate in its source sentence that differs from the input's (0: off)"}
          context_width: {type: integer, minimum: 1, maximum: 4, default: 1, description: "neighbours each side compared by the context term; offset d counts 1/d"}
          context_viseme_cost: {type: number, minimum: 0, maximum: 1, default: 0.5, description: "context term for a neighbour of the same viseme class but another phone (1 = a full mismatch)"}
          emotion_weight: {type: number, minimum: 0, default: 0.0, description: "extension: + w per candidate of another emotion than the wanted one (matters with cross_emotion; 0: off)"}
          rank: {type: string, enum: [marginal, unary, disjoint], default: marginal, description: "order of the alternatives averaged by average_n: min-marginal cost, own per-phone cost, or disjoint whole paths"}
          rank_context_weight: {type: number, minimum: 0, default: 0.0, description: "context term added for ranking the alternatives only"}
          rank_duration_weight: {type: number, minimum: 0, default: 0.0, description: "duration term added for ranking the alternatives only"}
      warp: {type: string, enum: [dtw, linear], default: dtw, description: "time-warping of each node onto its input phoneme: DTW on the prosody curves (paper 4.3) or uniform scaling"}
      blend: {type: boolean, default: true, description: "join jump matches (paper 4.3): transition example, else extension + cross-blend"}
      examples: {type: boolean, default: true, description: use a connected graph pair with the same two phones as the transition example}
      blend_window_s: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "cross-blend a jump only this long (s) on each side of the joint; null: over both whole segments (paper 4.3)"}
      cross_emotion: {type: boolean, default: false, description: "extension: candidates of every emotion, each node moved to the wanted emotion's per-coefficient mean and spread (animepipe.synthesis.synthesize.emotion_view); false: the wanted emotion's nodes (paper)"}
      cross_emotion_groups: {type: array, items: {type: string, enum: [lips, upper, head]}, default: [lips], description: "groups taken from the cross-emotion search; the others come from the wanted emotion's own nodes (the paper's search)"}
      emotion_classifier: {type: string, enum: [real_speech, database], default: real_speech, description: "without a given emotion: the shipped real-speech classifier (unseen speakers) or the database's SVM (models/svm.h5, the paper's Table I model of the capture's voice)"}
      prosody_norm: {type: string, enum: [none, utterance], default: none, description: "utterance: the clip's prosody features standardised over the clip and moved to the database's mean and spread before they are compared with it (issue 23)"}
      average_n: {type: integer, minimum: 1, maximum: 32, default: 1, description: "extension: mean of the n node sequences of lowest min-marginal cost per phoneme (1: the single searched path, paper)"}
      average_groups: {type: array, items: {type: string, enum: [lips, upper, head]}, default: [lips], description: "groups averaged by average_n; the others keep the searched path's curves"}
      average_temperature: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "weights exp(-(min-marginal - path cost) / T) for the averaged sequences; null: equal weights"}
      smooth: {type: boolean, default: true, description: low-pass every group with the cut-offs learned from the database}
      smoothing:
        type: object
        default: {}
        additionalProperties: false
        description: the learned low-pass filter (animepipe.synthesis.postprocess.LowPassSmoother)
        properties:
          energy: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.99, description: share of each component's energy below its cut-off}
          order: {type: integer, minimum: 1, maximum: 10, default: 4, description: Butterworth order (applied forwards and backwards)}
          min_cutoff_hz: {type: number, exclusiveMinimum: 0, default: 1.0, description: floor of the learned cut-offs (Hz)}
          passband_gain: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.95, description: filter gain at the cut-off}
      min_gap_s: {type: number, minimum: 0, default: 0.02, description: a gap between phonemes longer than this (s) becomes silence}
      refine:
        type: object
        default: {}
        additionalProperties: false
        description: "extension: ridge regression from the synthesized lip components in context, phones, visemes and emotion to the recorded ones, learned by leave-one-sentence-out synthesis of the training utterances (animepipe.synthesis.refine)"
        properties:
          enabled: {type: boolean, default: true, description: "fit R/models/refiner.npz and apply it (false: the synthesized curves as they are, paper)"}
          group: {type: string, enum: [lips], default: lips}
          synth_context_s: {type: number, minimum: 0, default: 0.1, description: synthesized components this far each side (s)}
          synth_step_s: {type: number, exclusiveMinimum: 0, default: 0.0333, description: step of those offsets (s)}
          viseme_context_s: {type: number, minimum: 0, default: 0.2, description: viseme labels this far each side (s)}
          viseme_step_s: {type: number, exclusiveMinimum: 0, default: 0.025}
          phone_context_s: {type: number, minimum: 0, default: 0.1, description: phone labels this far each side (s)}
          phone_step_s: {type: number, exclusiveMinimum: 0, default: 0.05}
          audio_context_s: {type: array, items: {type: [number, "null"], minimum: 0}, minItems: 1, default: [null, 0.2], description: "candidate windows (s each side) of the audio features (audio_features) as inputs; null: no audio features; chosen with the penalty by the cross-validation"}
          audio_step_s: {type: number, exclusiveMinimum: 0, default: 0.0333}
          audio_features: {type: string, enum: [rasta, rasta_mfcc], default: rasta_mfcc, description: "audio inputs: the RASTA-PLP prosody features, or those and 13 MFCCs (better on real speech of unseen speakers, bench lipsync)"}
          audio_norm: {type: string, enum: [none, utterance], default: utterance, description: "utterance: every audio column standardised over the clip (another voice or microphone compares like with like); none: as they are"}
          alphas: {type: array, items: {type: number, exclusiveMinimum: 0}, minItems: 1, default: [10, 100, 300, 1000, 3000, 10000, 30000, 100000], description: ridge penalties tried by cross-validation}
          n_folds: {type: integer, minimum: 2, default: 5, description: cross-validation folds (whole sentences)}
      baselines:
        type: object
        default: {}
        additionalProperties: false
        description: the held-out regression's baselines (animepipe.evaluation.baselines)
        properties:
          ridge:
            type: object
            default: {}
            additionalProperties: false
            properties:
              context: {type: integer, minimum: 0, default: 24, description: frames of audio context on each side}
              stride: {type: integer, minimum: 1, default: 4, description: step between context frames}
              alphas: {type: array, items: {type: number, exclusiveMinimum: 0}, minItems: 1, default: [1.0, 10.0, 100.0, 1000.0], description: ridge strengths tried (leave-utterances-out CV)}
              n_folds: {type: integer, minimum: 2, default: 5}
      evaluate:
        type: object
        default: {}
        additionalProperties: false
        properties:
          mouth:
            type: [array, "null"]
            items: {type: string}
            minItems: 2
            maxItems: 2
            default: null
            description: "the two markers whose distance is the mouth opening; null: the lip pair that varies most in the recording"
  emotion_map:
    type: object
    additionalProperties: false
    default: {}
    description: emotion mapping (paper section 5)
    properties:
      variance: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.999}
      max_components: {type: integer, minimum: 2, default: 20}
      threshold: {type: number, minimum: 0, default: 0.05}
      use_variance: {type: boolean, default: false}
      n_emotion: {type: [integer, "null"], minimum: 1, default: null}
      n_centres: {type: integer, minimum: 2, default: 250}
      width_scale: {type: number, exclusiveMinimum: 0, default: 1.0}
      ridge: {type: number, minimum: 0, default: 1.0e-9}
      linear: {type: string, enum: [none, offset, diagonal, full], default: offset}
      clip: {type: boolean, default: true}
      keep_residual: {type: boolean, default: true, description: "keep the face motion outside the ICA basis when applying a map"}
      blend_s: {type: number, minimum: 0, default: 0.3}
  classify:
    type: object
    default: {}
    additionalProperties: false
    description: SVM emotion classifier from speech (animepipe.emotion.classify, paper section 6 and Table I)
    properties:
      kernel: {type: string, enum: [linear, rbf], default: linear}
      features: {type: string, enum: [paper, best], default: paper}
      n_cepstrum: {type: integer, minimum: 1, maximum: 4000, default: 500}
      C: {type: number, exclusiveMinimum: 0, default: 1.0}
      gamma: {oneOf: [{const: scale}, {type: number, exclusiveMinimum: 0}], default: scale}
      speaker_norm: {type: [boolean, "null"], default: null}
      C_grid: {type: [array, "null"], items: {type: number, exclusiveMinimum: 0}, minItems: 1, default: null}
      gamma_grid: {type: [array, "null"], items: {type: number, exclusiveMinimum: 0}, minItems: 1, default: null}
      n_components: {type: integer, minimum: 1, maximum: 256, default: 16}
      fisher_weight: {type: number, minimum: 0, maximum: 1, default: 0.25}
      calibration: {type: string, enum: [temperature, sigmoid], default: temperature, description: "CalibratedClassifierCV method: temperature keeps the SVM's decision as the most probable class"}
      calibration_folds: {type: integer, minimum: 2, maximum: 20, default: 5}
      table1:
        type: object
        default: {}
        additionalProperties: false
        description: the Table I harness (paper features, the section's C and gamma)
        properties:
          n_cepstrum: {type: array, items: {type: integer, minimum: 1, maximum: 4000}, minItems: 1, default: [50, 100, 500, 1000]}
          kernels: {type: array, items: {type: string, enum: [linear, rbf]}, minItems: 1, default: [linear, rbf]}
      best:
        type: object
        default: {}
        additionalProperties: false
        description: the configuration for real multi-speaker speech (benchmark best_ figures)
        properties:
          kernel: {type: string, enum: [linear, rbf], default: rbf}
          features: {type: string, enum: [paper, best], default: best}
          n_cepstrum: {type: integer, minimum: 1, maximum: 4000, default: 500, description: only with paper features}
          C: {type: number, exclusiveMinimum: 0, default: 1.0, description: used when C_grid is null}
          gamma: {oneOf: [{const: scale}, {type: number, exclusiveMinimum: 0}], default: scale}
          speaker_norm: {type: [boolean, "null"], default: true}
          C_grid: {type: [array, "null"], items: {type: number, exclusiveMinimum: 0}, minItems: 1, default: [1.0, 10.0, 100.0]}
          gamma_grid: {type: [array, "null"], items: {type: number, exclusiveMinimum: 0}, minItems: 1, default: [0.5, 1.0, 2.0]}
          n_components: {type: integer, minimum: 1, maximum: 256, default: 16, description: GMM components of the Fisher vector}
          fisher_weight: {type: number, minimum: 0, maximum: 1, default: 0.25, description: "scale of the Fisher-vector columns after MinMax (their share of the kernel distance)"}
          calibration: {type: string, enum: [temperature, sigmoid], default: temperature}
          calibration_folds: {type: integer, minimum: 2, maximum: 20, default: 5}
  render:
    type: object
    default: {}
    additionalProperties: false
    description: mapping motion onto a face mesh and rendering frames, video, contact sheet (animepipe.render)
    properties:
      head: {type: string, enum: [ict, procedural], default: ict, description: "without a user mesh: ict (the ICT-FaceKit head shipped with animepipe, solved blendshape weights) or procedural (the demo face R/capture/face/face.obj, region-wise RBF)"}
      lid_blinks: {type: boolean, default: true, description: "ict head: blink weights from the eyelid markers' gap closure (share of the rig's full blink) instead of the solve's"}
      fixed_gaze: {type: boolean, default: true, description: "ict head: the eyes look ahead (the eyeLook shapes left out of the solve: face markers do not see the gaze)"}
      mesh: {type: [string, "null"], default: null, description: "user face OBJ (overrides head; null: render.head)"}
      binding: {type: [string, "null"], default: null, description: "marker binding JSON of that mesh"}
      regions: {type: [string, "null"], default: null, description: "separate vertex-region JSON (else the binding's)"}
      rest: {type: [string, "null"], default: null, description: "one-frame track of marker rest positions"}
      units: {type: [string, "null"], enum: [mm, cm, m, in, null], default: null, description: "mesh units (null: the binding's)"}
      fps: {type: number, exclusiveMinimum: 0, maximum: 240, default: 30}
      heldout_clips: {type: integer, minimum: 0, default: 2, description: "held-out takes rendered and exported besides the batch clips"}
      width: {type: integer, minimum: 16, maximum: 8192, multipleOf: 2, default: 640}
      height: {type: integer, minimum: 16, maximum: 8192, multipleOf: 2, default: 480}
      formats:
        type: array
        items: {type: string, enum: [png, exr]}
        uniqueItems: true
        default: [png, exr]
      png_compression: {type: integer, minimum: 0, maximum: 9, default: 1}
      exr_dtype: {type: string, enum: [half, float], default: half}
      exr_compression: {type: string, enum: [none, rle, zip, zips, piz, pxr24, b44, dwaa, dwab], default: rle}
      threads: {type: integer, minimum: 1, maximum: 64, default: 2, description: frame writer threads}
      rbf:
        type: object
        default: {}
        additionalProperties: false
        properties:
          kernel:
            type: string
            enum: [linear, thin_plate_spline, cubic, quintic, multiquadric, inverse_multiquadric,
                   inverse_quadratic, gaussian]
            default: linear
          degree: {type: [integer, "null"], enum: [0, 1, null], default: null, description: "null: 1 where a region's markers span 3D, else 0"}
          smoothing: {type: number, minimum: 0, default: 0.0}
          epsilon: {type: [number, "null"], exclusiveMinimum: 0, default: null}
          blend_mm: {type: number, minimum: 0, default: 10.0, description: "half-width of the region blend band, mm along the surface"}
          falloff_mm:
            type: [array, "null"]
            items: {type: number, minimum: 0}
            minItems: 2
            maxItems: 2
            default: [30.0, 80.0]
            description: "(near, far): vertices farther than near from their region's markers move less, beyond far not at all (null: off)"
      head_motion: {type: boolean, default: true, description: apply the rigid head motion}
      shading: {type: string, enum: [gouraud, phong], default: gouraud}
      cull: {type: boolean, default: true, description: skip back faces (oriented meshes)}
      samples: {type: integer, enum: [0, 2, 4, 8], default: 0, description: "MSAA samples (0: none; on llvmpipe 2 or 4 double the draw time)"}
      fxaa: {type: boolean, default: true, description: "anti-aliasing by one FXAA pass after drawing (a few ms a frame)"}
      camera:
        type: object
        default: {}
        additionalProperties: false
        properties:
          fov_deg: {type: number, exclusiveMinimum: 1, maximum: 120, default: 22}
          azimuth_deg: {type: number, minimum: -180, maximum: 180, default: 15}
          elevation_deg: {type: number, minimum: -89, maximum: 89, default: 5}
          distance_mm: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "null: fit the framed points"}
          frame: {type: string, enum: [markers, mesh], default: markers, description: what the view must hold}
          margin: {type: number, exclusiveMinimum: 0, default: 1.2}
          forward: {type: array, items: {type: number}, minItems: 3, maxItems: 3, default: [0, 0, 1], description: "face's forward axis, head coordinates"}
          up: {type: array, items: {type: number}, minItems: 3, maxItems: 3, default: [0, 1, 0]}
      lights:
        type: array
        maxItems: 8
        items:
          type: object
          additionalProperties: false
          required: [direction]
          properties:
            direction: {type: array, items: {type: number}, minItems: 3, maxItems: 3, description: "towards the light, camera coordinates"}
            color: {type: array, items: {type: number, minimum: 0}, minItems: 3, maxItems: 3, default: [1, 1, 1]}
            intensity: {type: number, minimum: 0, default: 1.0}
        default:
          - {direction: [0.45, 0.55, 1.0], color: [1.0, 0.96, 0.9], intensity: 1.5}
          - {direction: [-0.9, 0.1, 0.5], color: [0.8, 0.86, 1.0], intensity: 0.45}
          - {direction: [0.0, 0.7, -1.0], color: [1.0, 1.0, 1.0], intensity: 0.5}
      ambient: {type: number, minimum: 0, default: 0.06}
      material:
        type: object
        default: {}
        additionalProperties: false
        properties:
          color: {type: array, items: {type: number, minimum: 0, maximum: 1}, minItems: 3, maxItems: 3, default: [0.86, 0.67, 0.57], description: sRGB skin}
          specular: {type: number, minimum: 0, default: 0.12}
          shininess: {type: number, minimum: 1, default: 24}
          colors:
            type: object
            additionalProperties: {type: array, items: {type: number, minimum: 0, maximum: 1}, minItems: 3, maxItems: 3}
            default: {"*Teeth*": [0.92, 0.89, 0.8], "*Gums*": [0.7, 0.32, 0.32], "*Sclera*": [0.93, 0.93, 0.9],
                      "*Iris*": [0.28, 0.2, 0.14], "*mouth*": [0.3, 0.08, 0.08], "*cavity*": [0.3, 0.08, 0.08],
                      "*GumsTongue*": [0.42, 0.15, 0.15], "*MouthSocket*": [0.17, 0.05, 0.05], "*EyeSocket*": [0.12, 0.06, 0.05],
                      "*EyeWhite*": [0.9, 0.88, 0.85], "*Pupil*": [0.03, 0.03, 0.03]}
            description: "sRGB colour per OBJ material name pattern (usemtl)"
          hide:
            type: array
            items: {type: string}
            default: ["*Lacrimal*", "*EyeBlend*", "*EyeOcclusion*", "*EyeLashes*", "*Cornea*", "*EyeBack*", "*EyeSocket*"]
            description: "material name patterns not drawn (the ICT-FaceKit head's: animepipe.render.ict.split_materials)"
      texture: {type: [string, "null"], default: null, description: "sRGB image for the mesh's UVs"}
      background: {type: array, items: {type: number, minimum: 0, maximum: 1}, minItems: 3, maxItems: 3, default: [0.42, 0.43, 0.45], description: "sRGB backdrop (neutral grey)"}
      video:
        type: object
        default: {}
        additionalProperties: false
        properties:
          crf: {type: integer, minimum: 0, maximum: 51, default: 20}
          preset: {type: string, enum: [ultrafast, superfast, veryfast, faster, fast, medium, slow, slower, veryslow], default: veryfast}
          threads: {type: integer, minimum: 1, maximum: 16, default: 1}
      contact:
        type: object
        default: {}
        additionalProperties: false
        properties:
          columns: {type: integer, minimum: 1, default: 6}
          rows: {type: integer, minimum: 1, default: 4}
          width: {type: integer, minimum: 16, default: 200, description: thumbnail width, pixels}
  export:
    type: object
    default: {}
    additionalProperties: false
    description: blendshape weights (ARKit CSV, glTF) and marker CSV (animepipe.export)
    properties:
      rig: {type: string, enum: [auto, ict, pca], default: auto, description: "ict: the ICT-FaceKit head; pca: the demo face with PCA-mode shapes; auto: ict (rig_dir when it exists, else the shipped head)"}
      rig_dir: {type: [string, "null"], default: null, description: "ICT-FaceKit folder (generic_neutral_mesh.obj, expression_deltas.npz); null: the head shipped with animepipe (animepipe/render/data/ict_head.npz)"}
      fps: {type: [number, "null"], exclusiveMinimum: 0, maximum: 240, default: 60, description: "weights per second (null: the motion's rate)"}
      smoothness: {type: number, minimum: 0, default: 1.0, description: "weight of the squared frame-to-frame weight change (mm^2)"}
      ridge: {type: number, minimum: 0, default: 0.001}
      max_iter: {type: integer, minimum: 1, default: 3000}
      head_motion: {type: boolean, default: true, description: "head angles in the CSV, head rotation in the glTF"}
      markers_world: {type: boolean, default: true, description: "marker CSV in world (else head) coordinates"}
      pca_modes: {type: integer, minimum: 1, maximum: 50, default: 6, description: PCA axes per group (pca rig)}
      pca_sigma: {type: number, exclusiveMinimum: 0, default: 2.5, description: standard deviations at full weight (pca rig)}
      bind_materials:
        type: array
        items: {type: string}
        default: ["M_Face"]
        description: rig material patterns markers may bind to
      hide:
        type: array
        items: {type: string}
        default: ["*Lacrimal*", "*EyeBlend*", "*EyeOcclusion*", "*EyeLashes*"]
        description: rig material patterns left out of the export
      landmarks:
        type: object
        additionalProperties: {type: integer, minimum: 0}
        default: {NOSE_TIP: 4857, HEAD_NOSE: 978, NOSE_BASE: 1147, NOSE_AL_L: 3360, NOSE_AL_R: 1140, LIP_U0: 0,
                  LIP_L0: 5518, LIP_CORNER_L: 6213, LIP_CORNER_R: 5708, LIP_U1_L: 4275, LIP_U1_R: 2081,
                  LIP_L2_L: 6461, LIP_L2_R: 5957, CHIN_C: 966, BROW_L1: 3615, BROW_R1: 1401, BROW_L3: 4114,
                  BROW_R3: 1914, BROW_L4: 2509, BROW_R4: 268, LID_UP_L: 3751, LID_UP_R: 1537, LID_LO_L: 3732,
                  LID_LO_R: 1518}
        description: "marker label -> rig vertex (ICT-FaceKit 68-landmark vertices), for the similarity onto the rig"
      warp: {type: boolean, default: true, description: "thin-plate warp after the similarity: landmarks land exactly"}
      rigid_groups:
        type: array
        items: {type: string}
        default: [head]
        description: "marker groups fixed to the skull: in head coordinates no rig shape moves them, whatever the rig's skin under them does"
      calibrate_mm: {type: number, minimum: 0, default: 5.0, description: "ict rig: radius (rig mm) within which each marker's binding moves to the vertex that best reproduces the training motion (animepipe export-bind); 0: the geometric binding"}
      calibrate_frames: {type: integer, minimum: 100, default: 4000, description: "training frames (evenly spaced, at the export rate) the calibration uses at most"}
  video:
    type: object
    additionalProperties: false
    default: {}
    description: motion capture from talking-face video (animepipe.capture.video)
    properties:
      clips: {type: [string, "null"], default: null, description: "folder of talking-face clips with transcripts (workflow/rules/video.smk); null: off"}
      rate: {type: [number, "null"], exclusiveMinimum: 0, default: 120, description: "marker rate of the written capture, Hz; null: the video's"}
      audio_rate: {type: integer, minimum: 8000, default: 48000, description: audio rate of the C3D analog channel and WAV, Hz}
      interocular_mm: {type: number, exclusiveMinimum: 0, default: 63.0, description: eye-centre distance each clip is scaled to, mm}
      normalise_speakers: {type: boolean, default: true, description: shared rest face and face size for all speakers}
      rest_quantile: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.15, description: share of a speaker's frames (mouth most closed) giving the rest pose}
      heldout_every: {type: integer, minimum: 0, default: 5, description: every n-th clip is held out (0 none)}
      default_emotion: {type: string, enum: [neutral, happy, sad, angry, frustrated], default: neutral}
      emotions:
        type: object
        default: {}
        description: emotion code in file names (CREMA-D) to one of the five emotions; null skips the clip
        additionalProperties: {enum: [neutral, happy, sad, angry, frustrated, null]}
      min_detection_confidence: {type: number, minimum: 0, maximum: 1, default: 0.5}
      min_tracking_confidence: {type: number, minimum: 0, maximum: 1, default: 0.5}
      bridge_margin_s: {type: [number, "null"], minimum: 0, default: 0.1, description: "motion database (bench video; the workflow's rule normalise_articulation, before the normalisation): frames without a face are bridged linearly (animepipe.capture.video.repair), with this many seconds of tracked frames each side; null: keep the cleaning stage's fill"}
      normalise_articulation: {type: boolean, default: true, description: "motion database (bench video; the workflow when the capture has a speaker table video.tsv: rule normalise_articulation -> R/tracks_db): each training speaker's expression (offsets from their rest pose) scaled to the median training speaker's RMS lip amplitude (animepipe.capture.video.articulation); the clip synthesized is never scaled"}
      select:
        type: array
        minItems: 1
        default: [{}]
        items: {type: object}
        description: "bench video: candidate overrides of the synthesis section; with more than one, each clip's is chosen by cross-validation among the other clips (best inner mouth-opening r)"
      select_groups: {type: integer, minimum: 3, default: 9, description: "bench video: groups the clips are dealt into for that selection (a database per pair of groups)"}
  batch:
    type: object
    default: {}
    additionalProperties: false
    description: batch synthesis (one clip per row of a sheet)
    properties:
      sheet:
        type: [string, "null"]
        default: null
        description: "TSV with columns clip, audio[, transcript, emotion, intensity, spans]; null: the demo sentences"
      chunk_clips:
        type: integer
        minimum: 0
        default: 0
        description: "0: one synthesis job per clip; N: one job per N clips, one process opening the database once"
  regression:
    type: object
    default: {}
    additionalProperties: false
    description: regression runs over the held-out sentences (animepipe.evaluation.regress)
    properties:
      reference:
        type: [string, "null"]
        default: null
        description: "reference metrics TSV (metric, reference, tolerance, better); null: config/reference/{preset}.tsv"
