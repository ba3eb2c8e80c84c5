# An analysis, not a trained method: Ours' actor (trained with global communication) run with
# listening switched off (σ = 0, as Local), to measure what listening does to a trained Ours.
#   mtorch-eval methods=[ours,ours_nolisten] allow_method_mismatch=true checkpoint_dir=DIR
# with DIR/ours_nolisten holding Ours' checkpoints (docs/experiments.md).
defaults: [ours, _self_]
global_comm: false
name: ours_nolisten
