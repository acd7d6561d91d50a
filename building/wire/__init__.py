"""The wire format: key expressions (``keys``), messages (``messages``) and drop accounting (``drops``).

Pure data: nothing here opens a session or touches a socket (that is ``building.transport``).
"""
