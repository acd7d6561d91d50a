"""What the plant, the zone controllers and the orchestrator share: the scenario domain
(``building.scenario``), the wire format (``building.wire``) and the transport (``building.transport``).
"""
