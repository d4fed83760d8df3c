# The DAG, one entry per registered stage (app/registry.py). Each entry is what the stage's declaration implies
# (pipeline/dvc_check.py; tests/app/test_registry.py fails when the two drift apart).
vars:
  - params.yaml

stages:
  simulate:
    foreach: ${simulate}
    do:
      cmd: octo simulate --params params.yaml --params-section simulate.${key} --out data/${key}/raw
      deps:
        - stages/simulate
        - schemas
        - pipeline
      params:
        - simulate.${key}
      outs:
        - data/${key}/raw

  decode:
    foreach: ${sequences}
    do:
      cmd: octo decode data/${item} --params params.yaml
      deps:
        - data/${item}/raw
        - stages/decode
        - schemas
        - pipeline
      params:
        - decode
      outs:
        - data/${item}/decoded

  clock_sync:
    foreach: ${sequences}
    do:
      cmd: octo clock-sync data/${item} --params params.yaml
      deps:
        - data/${item}/decoded
        - data/${item}/raw
        - stages/clock_sync
        - stages/simulate
        - schemas
        - pipeline
      params:
        - clock_sync
      outs:
        - data/${item}/synced

  odometry:
    foreach: ${sequences}
    do:
      cmd: octo odometry data/${item} --params params.yaml
      deps:
        - data/${item}/decoded
        - data/${item}/synced
        - data/${item}/raw
        - stages/odometry
        - stages/decode
        - stages/clock_sync
        - stages/simulate
        - schemas
        - pipeline
      params:
        - odometry
      outs:
        - data/${item}/odometry

  ground_truth:
    foreach: ${sequences}
    do:
      cmd: octo ground-truth data/${item} --params params.yaml
      deps:
        - data/${item}/odometry
        - data/${item}/synced
        - data/${item}/decoded
        - data/${item}/raw
        - stages/ground_truth
        - stages/odometry
        - stages/clock_sync
        - stages/decode
        - stages/simulate
        - schemas
        - pipeline
      params:
        - ground_truth
      outs:
        - data/${item}/ground_truth

  events:
    foreach: ${sequences}
    do:
      cmd: octo events data/${item} --params params.yaml
      deps:
        - data/${item}/decoded
        - data/${item}/synced
        - data/${item}/raw
        - stages/events
        - schemas
        - pipeline
      params:
        - events
      outs:
        - data/${item}/events

  windows:
    foreach: ${sequences}
    do:
      cmd: octo windows data/${item} --params params.yaml
      deps:
        - data/${item}/odometry
        - data/${item}/synced
        - data/${item}/decoded
        - data/${item}/events
        - data/${item}/ground_truth
        - data/${item}/raw
        - stages/windows
        - stages/odometry
        - stages/clock_sync
        - stages/decode
        - stages/events
        - stages/ground_truth
        - schemas
        - pipeline
      params:
        - windows
      outs:
        - data/${item}/windows

  report:
    foreach: ${sequences}
    do:
      cmd: octo report data/${item} --params params.yaml
      deps:
        - data/${item}/raw
        - data/${item}/decoded
        - data/${item}/synced
        - data/${item}/odometry
        - data/${item}/ground_truth
        - data/${item}/events
        - data/${item}/windows
        - stages/report
        - schemas
        - pipeline
      params:
        - report
      outs:
        - data/${item}/report

  train_tokenizer:
    foreach: ${train_tokenizer.modalities}
    do:
      cmd: octo train-tokenizer data --modality ${item} --params params.yaml
      deps:
        - data/mini/windows
        - stages/train_tokenizer
        - models
        - stages/windows
        - schemas
        - pipeline
      params:
        - train_tokenizer
      outs:
        - data/tokenizers/${item}
