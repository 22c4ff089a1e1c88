"""Work that runs side by side: executors by name and jobs (:mod:`.executors`), parameter studies
(:mod:`.study`), and the memory model that refuses a solve before it allocates (:mod:`.memory`)."""
