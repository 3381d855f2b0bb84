$schema: "https://json-schema.org/draft/2020-12/schema"
title: animepipe workflow configuration
description: >
  The config of the Snakemake workflow (config/config.yaml). Each stage owns one section;
  defaults given here fill keys the file leaves out.
type: object
additionalProperties: false
required: [markers]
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
  capture:
    type: object
    additionalProperties: false
    default: {}
    properties:
      source: {type: string, enum: [simulate, folder], default: simulate}
      preset: {type: string, enum: [tiny, demo, paper], default: demo}
      folder: {type: [string, "null"], default: null}
  markers:
    type: object
    required: [groups]
    properties:
      groups:
        type: object
        required: [head, upper, lips]
        additionalProperties: false
        properties:
          head: {type: array, items: {type: string}, minItems: 1}
          upper: {type: array, items: {type: string}, minItems: 1}
          lips: {type: array, items: {type: string}, minItems: 1}
  clean: {type: object, default: {}}
  align: {type: object, default: {}}
  prosody: {type: object, default: {}}
  decompose: {type: object, default: {}}
  graph: {type: object, default: {}}
  synthesis: {type: object, default: {}}
  emotion_map: {type: object, default: {}}
  classify: {type: object, default: {}}
  render: {type: object, default: {}}
  export: {type: object, default: {}}
  batch: {type: object, default: {}}
  regression: {type: object, default: {}}
