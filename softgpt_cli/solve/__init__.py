"""``softgpt solve``: the best action sequence toward any goal shape, found on the simulator itself."""
