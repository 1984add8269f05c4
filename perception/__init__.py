"""perception: Slot Attention (``slot_attention``), its metrics (``metrics``) and frames → object batches (``extract``).

AIR is not built yet (see DESIGN.md).
"""
