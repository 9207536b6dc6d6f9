// retask's page script: what the console's page does in the browser itself (console/gui/page.py installs it).
// viser builds the page from the server; HTML in the panel cannot send anything back and has no hover
// callback, and its widgets are found only by viser's DOM and Mantine's class names. Every selector on
// those names is in SEL below, so a viser upgrade that renames one is fixed here.
//
// CFG (set by page.py before this text): stop (the RUN-STOP button's id), pick (the hidden link box's id),
// lightLabel (the light-mode checkbox's label), lightFrameMs, softToastMs, staleMs (no heartbeat this long:
// lost), viewLabel (this browser's hidden view box), baseWidth, maxScale, panelPx (the panel's scale with the
// window and its width at scale 1).
(function (CFG) {
  if (window.__retaskPage) { return; }
  window.__retaskPage = 1;

  var SEL = {
    // viser 1.1 / Mantine 7: each labelled input sits in a Flex row with its <label for=id>
    row: 'div.mantine-Flex-root',
    stopButton: "button[id='" + CFG.stop + "']",
    pickLabel: "label[for='" + CFG.pick + "']",
    checkbox: 'input[type=checkbox]',
    // viser's connection status icon (ControlPanel.tsx: a tabler cloud-check while the websocket is open)
    connected: 'svg.tabler-icon-cloud-check',
    // the panel's scrolling element (Mantine ScrollArea)
    scroller: '.mantine-ScrollArea-viewport',
    // viser's notifications (Mantine Notifications, top-left of the scene by inline style)
    notifications: '.mantine-Notifications-root',
    notification: '.mantine-Notification-root',
    notificationTitle: '.mantine-Notification-title',
    notificationClose: '.mantine-Notification-closeButton',
    // viser's BrowserWarning.tsx
    softToastTitle: 'Software WebGL rendering detected',
    // uPlot's legend (the timeline plot): one row per series, its label in .u-label
    legendRow: '.u-legend .u-series',
    legendLabel: '.u-label',
    // our own markers (console/gui/text.py, banner.py, obligations.py, editor.py)
    banner: '[data-testid=retask-banner]',
    beat: '[data-retask-beat]',
    obligation: '[data-retask-ob]',
    obligations: '[data-testid=retask-obligations]',
    selectedRow: 'tr[data-selected=true]',
    resultEnd: '[data-testid=retask-result-end]',
  };

  // ---- styles: the pinned RUN-STOP (over the scene's bottom-left corner, outside the scrolling panel;
  // viser's notifications take the top-left), the hidden link box, the clickable rows
  var css =
    // (in rem: 230 px wide, 52 px high, 18 px text at viser's root size, growing with the page's scale)
    'div:has(> ' + SEL.stopButton + '){position:fixed;bottom:16px;left:16px;z-index:1000;width:15.55rem;' +
    'padding:0!important;margin:0!important}' +
    SEL.stopButton + '{--button-height:3.5rem;height:3.5rem;font-size:1.22rem;box-shadow:0 2px 8px rgba(0,0,0,.35)}' +
    'div:has(> ' + SEL.row + ' ' + SEL.pickLabel + '){display:none!important}' +
    'div:has(> ' + SEL.beat + '){display:none!important}' +
    SEL.obligation + '{cursor:pointer}' + SEL.obligation + ':hover{background:#f6e3f6}' +
    // the banner's own element stays at the top of the scrolling panel (pinBanner below moves it)
    'div:has(> ' + SEL.banner + '){position:relative;z-index:50;background:var(--mantine-color-body,#fff)}' +
    // notifications at the scene's bottom-right, beside the panel: they covered the scene's top-left
    SEL.notifications + '{top:auto!important;bottom:16px!important;left:auto!important;' +
    'right:calc(var(--retask-panel-w,400px) + 16px)!important}' +
    '#retask-lost{position:fixed;top:0;left:0;right:0;z-index:3000;pointer-events:none;display:none;' +
    'background:#b71c1c;color:#fff;font:bold 18px sans-serif;padding:10px 16px;text-align:center}' +
    '#retask-lost-stop{position:fixed;bottom:calc(3.5rem + 22px);left:16px;width:15.55rem;z-index:3000;pointer-events:none;' +
    'display:none;background:#212121;color:#fff;font:13px sans-serif;padding:6px 8px;border-radius:4px}';
  var style = document.createElement('style');
  style.setAttribute('data-retask', 'page');
  style.textContent = css;
  document.head.appendChild(style);

  // ---- RUN-STOP keys: Esc anywhere, Space outside text boxes
  var typing = function (t) {
    var n = (t && t.tagName) || '';
    return n == 'INPUT' || n == 'TEXTAREA' || (t && t.isContentEditable);
  };
  document.addEventListener('keydown', function (e) {
    if (e.key == 'Escape' || (e.key == ' ' && !typing(e.target))) {
      e.preventDefault();
      var b = document.querySelector(SEL.stopButton);
      if (b && !e.repeat) { b.click(); }
    }
  }, true);
  document.addEventListener('keyup', function (e) {
    if (e.key == ' ' && !typing(e.target)) { e.preventDefault(); }
  }, true);

  // ---- light render mode: tick this browser's box when WebGL is software (unless ?render=full), and
  // while it is ticked draw at most one frame every lightFrameMs. A frame that comes sooner is skipped (its
  // callbacks wait for the next one), never delayed by a timer: waiting lightFrameMs after each frame added
  // the cap to the render time, and light mode drew fewer frames than full mode (14.6 vs 19.4 fps). Every
  // callback of one frame gets that frame's timestamp, so the frame drawn runs all of them.
  var raf0 = window.requestAnimationFrame.bind(window);
  var caf0 = window.cancelAnimationFrame.bind(window);
  var lastFrame = -1e9, rafIds = {}, rafNext = 0;
  window.requestAnimationFrame = function (cb) {
    if (!window.__retaskLight) { return raf0(cb); }
    var id = --rafNext;  // our ids are negative: the browser's are positive
    var run = function (ts) {
      if (window.__retaskLight && ts != lastFrame && ts - lastFrame < CFG.lightFrameMs) {
        rafIds[id] = raf0(run);
        return;
      }
      delete rafIds[id];
      lastFrame = ts;
      cb(ts);
    };
    rafIds[id] = raf0(run);
    return id;
  };
  window.cancelAnimationFrame = function (id) {
    if (id < 0) { caf0(rafIds[id]); delete rafIds[id]; return; }
    caf0(id);
  };
  var soft = false;
  try {
    var gl = document.createElement('canvas').getContext('webgl');
    var ext = gl && gl.getExtension('WEBGL_debug_renderer_info');
    var r = ext ? gl.getParameter(ext.UNMASKED_RENDERER_WEBGL) : '';
    window.__retaskRenderer = r;
    soft = /SwiftShader|llvmpipe|softpipe|software/i.test(r);
  } catch (e) { /* no WebGL: nothing to decide */ }
  var auto = soft && !/render=full/.test(location.search);
  var autoDone = false;
  var labelled = function (label, sel) {  // the input of viser's row labelled so
    var f = Array.from(document.querySelectorAll(SEL.row)).find(function (d) {
      var l = d.querySelector('label');
      return l && l.textContent.trim() == label;
    });
    return f && f.querySelector(sel);
  };
  var lightBox = function () { return labelled(CFG.lightLabel, SEL.checkbox); };
  // viser's own "Software WebGL rendering detected" toast never closes by itself and covered the scene: once
  // light mode is chosen for that reason (its box says why) it is closed after softToastMs
  var autoAt = 0;
  var closeSoftToast = function () {
    document.querySelectorAll(SEL.notification).forEach(function (nt) {
      var t = nt.querySelector(SEL.notificationTitle);
      var x = nt.querySelector(SEL.notificationClose);
      if (t && x && t.textContent.indexOf(SEL.softToastTitle) == 0) { x.click(); }
    });
  };
  setInterval(function () {
    var b = lightBox();
    if (!b) { return; }
    if (auto && !autoDone) { autoDone = true; autoAt = Date.now(); if (!b.checked) { b.click(); } }
    window.__retaskLight = b.checked;
    if (autoAt && Date.now() - autoAt > CFG.softToastMs) { closeSoftToast(); }
  }, 300);

  // ---- the panel and its text scale with the window (at 1920 px the panel stayed 384 px wide with ~11 px
  // text): the root font size (viser's 92.5 %, every Mantine size is in rem) times the scale, and the panel's
  // width told to the console through this browser's hidden view box (viser docks it at a width in px)
  // (sent again every 2 s while the panel is not at its width: viser's dock once kept the wider width)
  var viewScale = 0, viewN = 0, viewSent = 0;
  var scalePage = function () {
    var s = Math.max(1, Math.min(CFG.maxScale, window.innerWidth / CFG.baseWidth));
    s = Math.round(s * 100) / 100;
    var i = labelled(CFG.viewLabel, 'input');
    if (!i) { return; }
    var v = document.querySelector(SEL.scroller);
    var off = v && Math.abs(v.getBoundingClientRect().width - Math.round(CFG.panelPx * s)) > 4;
    if (s == viewScale && !(off && Date.now() - viewSent > 2000)) { return; }
    viewSent = Date.now();
    document.documentElement.style.fontSize = s > 1 ? (92.5 * s).toFixed(2) + '%' : '';
    viewScale = s;
    var row = i.closest(SEL.row);
    if (row && row.parentElement) { row.parentElement.style.display = 'none'; }
    Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, 'value').set.call(i, s + '#' + (++viewN));
    i.dispatchEvent(new Event('input', { bubbles: true }));
  };
  window.addEventListener('resize', scalePage);
  setInterval(scalePage, 500);

  // ---- the banner pinned: the panel scrolls (Mantine's ScrollArea, with an overflow:hidden element between
  // it and the banner, so CSS sticky cannot work): its element is shifted down by as much as the panel has
  // scrolled past it, on every scroll and every 250 ms (content above it may change size)
  var pinBanner = function () {
    var b = document.querySelector(SEL.banner);
    var w = b && b.parentElement;
    var v = b && b.closest(SEL.scroller);
    if (!w || !v) { return; }
    var pw = Math.max(0, Math.round(window.innerWidth - v.getBoundingClientRect().left)) + 'px';
    if (document.documentElement.style.getPropertyValue('--retask-panel-w') != pw) {
      document.documentElement.style.setProperty('--retask-panel-w', pw);
    }
    var cur = w.__retaskShift || 0;
    var natural = w.getBoundingClientRect().top - cur;
    var shift = Math.max(0, Math.round(v.getBoundingClientRect().top - natural));
    if (shift != cur) {
      w.__retaskShift = shift;
      w.style.transform = shift ? 'translateY(' + shift + 'px)' : '';
      w.style.boxShadow = shift ? '0 2px 6px rgba(0,0,0,.25)' : '';
    }
  };
  document.addEventListener('scroll', pinBanner, true);
  window.addEventListener('resize', pinBanner);
  setInterval(pinBanner, 250);

  // ---- a page that loses its console says so: viser's websocket closed (its status icon gone), or no
  // heartbeat from the console (BannerPanel bumps data-retask-beat at every panel update) for staleMs
  var lost = document.createElement('div');
  lost.id = 'retask-lost';
  lost.setAttribute('data-testid', 'retask-disconnected');
  document.body.appendChild(lost);
  var lostStop = document.createElement('div');
  lostStop.id = 'retask-lost-stop';
  lostStop.textContent = 'No connection to the console: this button cannot stop the robot from here.';
  document.body.appendChild(lostStop);
  var beat = '', beatAt = Date.now(), wasUp = false;
  setInterval(function () {
    var e = document.querySelector(SEL.beat);
    var now = Date.now();
    var v = e ? e.getAttribute('data-retask-beat') : '';
    if (v != beat) { beat = v; beatAt = now; }
    var up = !!document.querySelector(SEL.connected);
    wasUp = wasUp || up;
    var text = '';
    if (wasUp && !up) {
      text = 'DISCONNECTED — robot state unknown';
    } else if (beat && now - beatAt > CFG.staleMs) {
      text = 'DISCONNECTED — robot state unknown (no word from the console for ' +
        Math.round((now - beatAt) / 1000) + ' s)';
    }
    lost.textContent = text;
    lost.style.display = lostStop.style.display = text ? 'block' : 'none';
    document.documentElement.toggleAttribute('data-retask-lost', !!text);
  }, 200);

  // ---- the plot's legend without the unused slack series (their label is blank: timeline_panel.UNUSED)
  setInterval(function () {
    document.querySelectorAll(SEL.legendRow).forEach(function (r) {
      var l = r.querySelector(SEL.legendLabel);
      var blank = !!l && l.textContent.trim() == '';
      if ((r.style.display == 'none') != blank) { r.style.display = blank ? 'none' : ''; }
    });
  }, 500);

  // ---- rows and phase nodes linked to the scene: "hover:NAME#n" / "click:NAME#n" into the hidden box
  var n = 0, hov = '';
  var send = function (v) {
    var l = document.querySelector(SEL.pickLabel);
    var i = l && l.closest(SEL.row).querySelector('input');
    if (!i) { return; }
    Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, 'value').set.call(i, v + '#' + (++n));
    i.dispatchEvent(new Event('input', { bubbles: true }));
  };
  var ob = function (t) {
    var e = t && t.closest && t.closest(SEL.obligation);
    return e ? e.dataset.retaskOb : '';
  };
  document.addEventListener('click', function (e) { var o = ob(e.target); if (o) { send('click:' + o); } }, true);
  document.addEventListener('mouseover', function (e) {
    var o = ob(e.target);
    if (o != hov) { hov = o; send('hover:' + o); }
  }, true);

  // ---- scroll into view: the selected row (after a click in the scene), a new Validate / Apply result
  var seen = {};
  var changed = function (sel, key, f) {
    var t = document.querySelector(sel);
    var s = t ? t.dataset[key] : '';
    if (s && s != (seen[sel] || '')) { seen[sel] = s; f(t); }
  };
  setInterval(function () {
    changed(SEL.obligations, 'selectSeq', function (t) {
      var r = t.querySelector(SEL.selectedRow);
      if (r) { r.scrollIntoView({ block: 'nearest' }); }
    });
    changed(SEL.resultEnd, 'seq', function (t) { t.scrollIntoView({ block: 'nearest' }); });
  }, 300);
})
