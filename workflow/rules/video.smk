# Motion capture from talking-face video (issue 11): a folder of clips -> a capture folder
# ({R}/video_capture: sessions.tsv, {utt}.c3d, {utt}.wav) that the clean stage reads like a C3D
# session. Active when config video.clips names the folder. The session sheet must exist before
# the DAG is planned, so a second run uses it: capture.source: folder, capture.folder:
# {R}/video_capture. Needs the optional dependency group `video` (MediaPipe 0.10.14).

if config.get("video", {}).get("clips"):
    from animepipe.videotrack.corpus import discover_clips as _discover_clips

    VIDEO_CLIPS = {c.utterance: str(c.path) for c in _discover_clips(config["video"]["clips"], config=config)}

    rule track_video:
        input:
            video=lambda wc: VIDEO_CLIPS[wc.vclip],
        output:
            landmarks=f"{R}/video_landmarks/{{vclip}}.npz",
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
            landmarks=expand(f"{R}/video_landmarks/{{vclip}}.npz", vclip=list(VIDEO_CLIPS)),
        output:
            sheet=f"{R}/video_capture/sessions.tsv",
            c3d=expand(f"{R}/video_capture/{{vclip}}.c3d", vclip=list(VIDEO_CLIPS)),
            wav=expand(f"{R}/video_capture/{{vclip}}.wav", vclip=list(VIDEO_CLIPS)),
        params:
            settings=settings("video"),
            clips=config["video"]["clips"],
            config=CFG_PATH,
            outdir=f"{R}/video_capture",
            cache=f"{R}/video_landmarks",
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

    add_targets(f"{R}/video_capture/sessions.tsv")
