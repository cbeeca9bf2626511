# Lightning's Trainer on one device, at spodify.config.TrainerConfig's values (one place).
# Print them with `python train.py --cfg job --package trainer`; set one with trainer.<key>=<value>,
# another Trainer argument with +trainer.<key>=<value>; several devices: trainer=ddp.
