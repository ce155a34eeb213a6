"""Built-in edit methods: MoRE (default) and the paper's baselines."""
