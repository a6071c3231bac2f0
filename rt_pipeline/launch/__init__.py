"""Running an experiment: lockstep in one process, real time with one process per lab computer, the observer alone
on closed-form motion, the latency benchmark and the soak."""
