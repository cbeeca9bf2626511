# Lightning DDP on several devices / nodes:
#   python train.py trainer=ddp trainer.devices=4                       # 4 GPUs on one machine
#   python train.py trainer=ddp trainer.devices=8 trainer.num_nodes=2   # under SLURM / torchrun, see docs/scaling.md
#   python train.py trainer=ddp trainer.accelerator=cpu trainer.devices=2   # CPU (gloo), for checks
# The other Trainer keys keep spodify.config.TrainerConfig's values (as trainer=default).
# batch_size is per device: the global batch is batch_size · devices · num_nodes (lr is not rescaled).
# Each rank trains on its shard of one shared permutation of α̂ (DeviceBatches), draws its own noise,
# and the logged losses are all-reduced; σ_data and the α normalisation come from the artifact on
# every rank, and the EMA stays identical on all ranks (run.json: replicas_in_sync).
strategy: ddp
devices: 2
num_nodes: 1
sync_batchnorm: false   # the MLP denoiser has no batch norm
