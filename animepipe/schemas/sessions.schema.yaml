$schema: "https://json-schema.org/draft/2020-12/schema"
title: session sheet row
description: >
  One row of sessions.tsv (tab-separated, header line): one recorded utterance of the
  capture session. Files {utterance}.c3d and {utterance}.wav lie beside the sheet.
type: object
additionalProperties: false
required: [utterance, sentence, transcript, emotion, take, split]
properties:
  utterance: {type: string, pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$", description: id and file stem}
  sentence: {type: string, pattern: "^[A-Za-z0-9_.-]+$", description: sentence id, shared by its takes and emotions}
  transcript: {type: string, minLength: 1}
  emotion: {type: string, enum: [neutral, happy, sad, angry, frustrated]}
  take: {type: integer, minimum: 1}
  split: {type: string, enum: [train, heldout]}
  c3d: {type: string, description: "capture file relative to the sheet (default {utterance}.c3d)"}
  wav: {type: string, description: "audio file relative to the sheet (default {utterance}.wav)"}
