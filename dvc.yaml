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
