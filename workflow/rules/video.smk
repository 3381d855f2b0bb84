# Motion capture from talking-face video (issue 11): a folder of clips -> a capture folder
# ({R}/video_capture: sessions.tsv, {utt}.c3d, {utt}.wav) that the clean stage reads like a C3D
# session. Active when config video.clips names the folder. The session sheet must exist before
# the DAG is planned, so a second run uses it: capture.source: folder, capture.folder:
# {R}/video_capture. Needs the optional dependency group `video` (MediaPipe 0.10.14).
# With that capture (its video.tsv names each utterance's speaker) and video.normalise_articulation,
# normalise_articulation bridges each training track's frames without a face (video.bridge_margin_s)
# and scales each training speaker's expression to the median speaker's lip amplitude into
# {R}/tracks_db, which decompose, graph and baselines read (database_tracks_dir in common.smk);
# held-out recordings stay as they are in {R}/tracks.

if config.get("video", {}).get("clips"):
    from animepipe.capture.video.corpus import discover_clips as _discover_clips

    VIDEO_CLIPS = {c.utterance: str(c.path) for c in _discover_clips(config["video"]["clips"], config=config)}

    rule track_video:
        input:
            video=lambda wc: VIDEO_CLIPS[wc.vclip],
        output:
            landmarks=L.video_landmarks(),
        params:
            settings=settings("video"),
            config=CFG_PATH,
        conda:
            ENV
        log:
            f"{LOGS}/track_video/{{vclip}}.log",
        benchmark:
            f"{BENCH}/track_video/{{vclip}}.tsv"
        threads: 1
        resources:
            mem_mb=2000,
            runtime=10,
        shell:
            "animepipe track-video {input.video:q} --config {params.config:q} "
            "--landmarks {output.landmarks:q} > {log:q} 2>&1"

    rule video_corpus:
        input:
            landmarks=expand(L.video_landmarks(), vclip=list(VIDEO_CLIPS)),
        output:
            sheet=L.capture_sheet(capture=L.video_capture),
            speakers=L.speakers(capture=L.video_capture),
            c3d=expand(L.capture_c3d("{vclip}", capture=L.video_capture), vclip=list(VIDEO_CLIPS)),
            wav=expand(L.capture_wav("{vclip}", capture=L.video_capture), vclip=list(VIDEO_CLIPS)),
        params:
            settings=settings("video"),
            clips=config["video"]["clips"],
            config=CFG_PATH,
            outdir=L.video_capture,
            cache=L.video_landmarks_dir,
        conda:
            ENV
        log:
            f"{LOGS}/video_corpus.log",
        benchmark:
            f"{BENCH}/video_corpus.tsv"
        threads: 1
        resources:
            mem_mb=4000,
            runtime=30,
        shell:
            "animepipe video-corpus {params.clips:q} -o {params.outdir:q} --config {params.config:q} "
            "--cache {params.cache:q} > {log:q} 2>&1"

    add_targets(L.capture_sheet(capture=L.video_capture))


if database_tracks_dir() != L.tracks_dir:
    # As bench video's database: each training track's frames without a face (no marker at all in
    # its raw capture, the C3D the clean job read) bridged linearly first, with
    # video.bridge_margin_s (null: no bridging, no capture read). A capture file that is missing
    # is left out, as in rule clean: that clean job fails on its own, so this one never runs.
    _BRIDGE_MARGIN_S = config["video"].get("bridge_margin_s")
    _DB_CAPTURES = [
        c
        for c in (_CAPTURE_PATH["c3d"][u] for u in TRAIN)
        if _BRIDGE_MARGIN_S is not None and (_CAPTURE_MADE_HERE or Path(c).is_file())
    ]
    _BRIDGE_ARGS = " ".join(
        ["--bridge-margin-s", "none"]
        if _BRIDGE_MARGIN_S is None
        else ["--bridge-margin-s", str(_BRIDGE_MARGIN_S), "--captures", *map(shlex.quote, _DB_CAPTURES)]
    )
    # only what the bridging and the normaliser read: other video settings refit nothing downstream
    _DB_SETTINGS = ("normalise_articulation", "rest_quantile", "bridge_margin_s")

    rule normalise_articulation:
        input:
            sheet=L.session,
            speakers=L.speakers(capture=CAPTURE),
            tracks=expand(L.track(), utt=TRAIN),
            captures=_DB_CAPTURES,
        output:
            tracks=expand(database_track(), utt=TRAIN),
            model=L.db("articulation"),
        params:
            settings=json.dumps({k: config["video"].get(k) for k in _DB_SETTINGS}, sort_keys=True),
            bridge=_BRIDGE_ARGS,
            config=CFG_PATH,
            outdir=lambda wc, output: str(Path(output.tracks[0]).parent),
        conda:
            ENV
        log:
            f"{LOGS}/normalise_articulation.log",
        benchmark:
            f"{BENCH}/normalise_articulation.tsv"
        threads: 1
        resources:
            mem_mb=3000,
            runtime=10,
        shell:
            "animepipe normalise-articulation --config {params.config:q} --sheet {input.sheet:q} "
            "--speakers {input.speakers:q} --tracks {input.tracks:q} --out-dir {params.outdir:q} "
            "-o {output.model:q} {params.bridge} > {log:q} 2>&1"

    add_targets(L.db("articulation"))
