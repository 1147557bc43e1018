"""Example agents and scenarios for cpm_traffic (``agent = "agents.platoon:PlatoonAgent"``)."""
