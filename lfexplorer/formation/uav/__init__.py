"""The vehicles: quadcopter dynamics and control cascade (:mod:`.dynamics`, :mod:`.params`),
the formation law and link signals (:mod:`.formation_law`), the topologies (:mod:`.topology`), and
the simulators: the reference one on ``solve_ivp`` (:mod:`.simulate`) and the batched RK4 one
(:mod:`.batch`, compiled in :mod:`.kernel`)."""
