"""retask operator console: viser scene, GUI and JSON websocket API on top of sim2d.Session."""
