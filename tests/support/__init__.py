"""Rigs the tests share (and the benchmarks in bench/ reuse; the tests never import bench/):
pickd and the simulated firmware as real processes, CPU hogs, the hypervisor-steal sampler,
hostile requests, the in-process HIL rig, the soak campaign."""
