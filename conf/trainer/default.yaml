# Lightning's Trainer on one device. The values are spodify.config.TrainerConfig's (one place):
# accelerator auto, devices 1, precision 32-true, max_steps 40000, val_check_interval 2000 steps, …
# Print them with `python train.py --cfg job --package trainer`; set one with trainer.<key>=<value>,
# another Trainer argument with +trainer.<key>=<value>; several devices: trainer=ddp.
