"""nearfield.render — see DESIGN §2."""
