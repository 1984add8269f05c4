"""The world models of DAFT-RL (Sec. 3, Appendix C.1) and the baselines they are compared with.

* ``config``       -- :class:`DAFTConfig`: DAFT's sizes and switches, ablations I–VII of Fig. A3
* ``base``         -- :class:`WorldModel`, the interface every model shares (loss terms, predict,
  rollout, test-time θ refinement) and the data normalisation
* ``graphs``       -- class template graphs and interaction patterns, as learnable binary edges
* ``interaction``  -- the dynamic interaction graph G_inter^t (a dNRI encoder)
* ``daft``         -- :class:`DAFTWorldModel`: per-(class, attribute) predictors, action binding, θ
* ``baselines``    -- GNN, self-attention and deep-sets world models
* ``losses``       -- every loss term, A1–A8 by the appendix's numbers and the project's own
* ``training``     -- the Lightning module of each step (what trains, how terms are weighed) and
  checkpoints
* ``metrics``      -- graph recovery (nSHD), binding and edge accuracy, θ R², prediction errors

docs/worldmodel.md maps each equation to the function that computes it.
"""
