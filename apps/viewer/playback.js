// The viewer page's own script, sent with the page (facevis_apps.viewer.ui reads this file when it builds
// the page). While the recording's audio plays, the audio element's clock drives the viewer's time (the
// state variable `t`, at most every 40 ms); the server asks for play, pause or a seek by setting the
// state variable `play_cmd` ({action, at, n}: `n` makes each request a new value).
(function () {
  // the audio element's clock drives the viewer's time while it plays
  let last = 0;
  function audio() { return document.getElementById('fv-audio'); }
  function loop() {
    const a = audio();
    if (!a || a.paused || !window.trame || !window.trame.state) { return; }
    const now = performance.now();
    if (now - last > 40) {
      last = now;
      const t0 = window.trame.state.get('audio_t0') || 0;
      window.trame.state.set('t', t0 + a.currentTime);
    }
    requestAnimationFrame(loop);
  }
  document.addEventListener('play', function (e) {
    if (e.target && e.target.id === 'fv-audio') {
      window.trame.state.set('playing', true);
      requestAnimationFrame(loop);
    }
  }, true);
  document.addEventListener('pause', function (e) {
    if (e.target && e.target.id === 'fv-audio') { window.trame.state.set('playing', false); }
  }, true);
  function hook() {
    if (!window.trame || !window.trame.state) { setTimeout(hook, 200); return; }
    // the server asks for play, pause or a seek through these counters
    window.trame.state.watch(['play_cmd'], function (cmd) {
      const a = audio();
      if (!a || !cmd) { return; }
      if (cmd.action === 'play') { a.currentTime = cmd.at; a.play().catch(function () {}); }
      else if (cmd.action === 'pause') { a.pause(); }
      else if (cmd.action === 'seek') { a.currentTime = cmd.at; }
    });
  }
  hook();
})();
