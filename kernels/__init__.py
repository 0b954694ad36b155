"""Warp kernels and helpers of warp-clumps: no IO and no orchestration here."""
