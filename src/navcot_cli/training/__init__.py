"""Training: build SFT samples from expert paths, build the embedded backbone, finetune, teacher-forced eval."""
