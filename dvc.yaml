vars:
  - params.yaml

stages:
  simulate:
    foreach: ${simulate}
    do:
      cmd: >-
        octo simulate --preset ${item.preset} --seed ${item.seed} --duration ${item.duration_s}
        --faults "${item.faults}" --out data/${key}/raw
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
      cmd: octo decode --bag data/${item}/raw/bag --rig data/${item}/raw/rig --out data/${item}/decoded
      deps:
        - data/${item}/raw
        - stages/decode
        - schemas
        - pipeline
      outs:
        - data/${item}/decoded

  clock_sync:
    foreach: ${sequences}
    do:
      cmd: >-
        octo clock-sync --decoded data/${item}/decoded --rig data/${item}/raw/rig --params params.yaml
        --out data/${item}/synced
      deps:
        - data/${item}/decoded
        - data/${item}/raw
        - stages/clock_sync
        - schemas
        - pipeline
      params:
        - clock_sync
      outs:
        - data/${item}/synced
