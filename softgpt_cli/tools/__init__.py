"""The tools, one module each (``base.Tool`` says what a tool is); ``world.TOOLS`` registers them."""
