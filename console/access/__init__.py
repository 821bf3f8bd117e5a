"""Who may steer the console: the users file and its passwords (``users``, ``users_cli``), who
is logged in from which browser (``logins``), who holds control (``control``), and the guards
on what a browser may send: the websocket's origin and TLS (``web_guard``), widget values and
uploads (``client_guard``)."""
