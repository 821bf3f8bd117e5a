"""What the console draws: the widgets and their text (``panels``, ``login_panel``), the 3D view
(``layers`` over ``geometry``), the *Why / trace* tables (``explain``), widget values read
back from a browser (``gui_values``) and text made inert before it is shown (``markup``)."""
