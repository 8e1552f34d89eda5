"""Training: the paper's three stages with one trainer.

    config.py       TrainConfig, presets tiny/sim/full per stage, key=value overrides, STAGES
    recipes.py      what each stage builds, feeds, freezes and saves (stage1.py: the action VLM)
    trainer.py      the loop: AdamW + warm-up/cosine, grad clipping, EMA, bf16 autocast on CUDA,
                    validation, checkpoints, SIGINT/SIGTERM, exact resume
    checkpoint.py   atomic checkpoint directories (safetensors + JSON, nothing pickled)
    cache.py        frozen-feature caches (build, read, stale detection)
    data.py         dataset mixture, held-out episodes, cached/raw items, collate
    sampler.py      resumable distributed weighted sampler
    distributed.py  torchrun: DDP (stages 2-3), FSDP2 fully_shard (stage 1), gloo on CPU
    optim.py        optimizer, schedule, EMA
    cli.py, cache_cli.py   `omega0 train ...`, `omega0 cache ...`
"""
