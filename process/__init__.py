"""nearfield.process — see DESIGN §2."""
