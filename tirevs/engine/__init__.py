"""The per-frame path shared by the daemon and replay: admission, the compiled kernel,
the published frames, the under-inflation monitor and checkpoints."""
