"""The profiling optimizer (paper §3.3): NSGA-II quality–size fronts per MLP width."""
