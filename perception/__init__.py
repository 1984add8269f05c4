"""perception: Slot Attention (``slot_attention``), AIR (``air``), metrics and frames → object batches (``extract``)."""
