# Prefect deployments of EgoEngine (Prefect 3). Deploy from the repository root:
#   make server    # terminal 1: a local Prefect server on 127.0.0.1:4200 (UI included)
#   make worker    # terminal 2: creates the process work pool if missing, starts a worker
#   make deploy    # registers the deployments below with the server
# then start a conversion from the UI (Deployments -> convert/convert -> Run -> Custom run)
# or `prefect deployment run convert/convert --param params='{"videos": [...], "store": ...}'`.
# Training: Deployments -> train/train, or
#   `prefect deployment run train/train --param params='{"store": ..., "out": ..., "steps": 1000}'`.
# Evaluation: Deployments -> evaluate/evaluate, or
#   `prefect deployment run evaluate/evaluate --param params='{"model": ..., "task": "mustard", "trials": 10}'`.
# Export: Deployments -> export/export, or
#   `prefect deployment run export/export --param params='{"store": ..., "format": "lerobot", "out": ...}'`.
name: egoengine
prefect-version: 3.9.4

build: null
push: null

# workers run flows from this checkout (process pool: same machine / shared file system)
pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ $EGOENGINE_ROOT }}"

deployments:
  - name: convert
    description: >-
      Convert egocentric episode folders into robot demonstrations (ingest, twin, retarget,
      solve; cached per stage in the store, one bad video fails alone).
    entrypoint: flows/convert.py:convert
    tags: [egoengine]
    work_pool:
      name: egoengine-process
      work_queue_name: default
    parameters: {}
  - name: convert-dask
    description: >-
      The convert flow with its stage tasks on a local Dask cluster of 2 processes (one
      many-core worker, a big batch); otherwise the same as convert.
    entrypoint: flows/convert.py:convert_dask
    tags: [egoengine, dask]
    work_pool:
      name: egoengine-process
      work_queue_name: default
    parameters: {}
  - name: train
    description: >-
      Train the flow-matching policy on episodes of a dataset store (selected by task /
      source / success / ids), with periodic checkpoints (a killed run resumes), loss
      artifacts and a model folder; cached by the selected episodes, the config and the
      training code version. Runs on CUDA when the worker has it.
    entrypoint: flows/train.py:train
    tags: [egoengine, train]
    work_pool:
      name: egoengine-process
      work_queue_name: default
    parameters: {}
  - name: evaluate
    description: >-
      Evaluate a trained policy closed loop in the synthetic world: per trial a fresh world
      of (task, seed) with the robot hand in the human's place, the policy driving it from
      the egocentric camera, the task's own success rule; eval.json (per-trial success, SR
      with a Wilson 95 % interval), a video grid and a contact sheet. The policy runs on
      CUDA when the worker has it.
    entrypoint: flows/evaluate.py:evaluate
    tags: [egoengine, evaluate]
    work_pool:
      name: egoengine-process
      work_queue_name: default
    parameters: {}
  - name: export
    description: >-
      Export episodes of a dataset store as a LeRobot dataset v3.0 folder (parquet + H.264
      MP4 + meta) or a Diffusion Policy ReplayBuffer zarr (format 2); cached by the selected
      episodes' content, the format and its options and the export code version (a re-run
      writes nothing while the output is still the same export).
    entrypoint: flows/export.py:export
    tags: [egoengine, export]
    work_pool:
      name: egoengine-process
      work_queue_name: default
    parameters: {}
