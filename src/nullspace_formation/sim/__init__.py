"""The one batched simulator: State, Evaluation and Batch, the compiled step, rollout."""
