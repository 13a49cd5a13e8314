"""nearfield.acquire — see DESIGN §2."""
