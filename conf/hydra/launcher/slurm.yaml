# SLURM through hydra-submitit-launcher (pip install 'spodify[cluster]'): one job per sweep point.
#   python train.py -m experiment=ablation_d hydra/launcher=slurm hydra.launcher.partition=gpu
# Each job: one node, one GPU, one task (Lightning then trains on that GPU). For DDP inside a
# job, set tasks_per_node = gpus_per_node = trainer.devices (Lightning reads SLURM's variables and
# starts no processes itself): hydra.launcher.gpus_per_node=4 hydra.launcher.tasks_per_node=4
# trainer=ddp trainer.devices=4. Other keys: python train.py hydra/launcher=slurm --cfg hydra.
defaults:
  - submitit_slurm

timeout_min: 240         # 100k steps at the paper's 100 it/s (A10G) are ~17 min; previews and encoding on top
nodes: 1
gpus_per_node: 1
tasks_per_node: 1
cpus_per_task: 8         # encoding (encoder.workers) and data; the artifact is cached after the first job
mem_gb: 64               # the R = 256 basis is 4.5 GB, the SVD of 1000 × 130³ peaks at 13 GB
signal_delay_s: 120      # submitit's warning signal this long before the time limit
max_num_timeout: 3       # submitit requeues a timed-out job up to 3 times; add ckpt_path=last to the
                         # sweep so a requeued job resumes from <run dir>/checkpoints/last.ckpt
