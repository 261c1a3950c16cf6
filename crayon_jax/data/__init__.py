"""Training data: splits, generation (sim + prompts -> shards) and loading."""
