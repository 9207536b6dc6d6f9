// retask's page script: what the console's page does in the browser itself (console/gui/page.py installs it).
// viser builds the page from the server; HTML in the panel cannot send anything back and has no hover
// callback, and its widgets are found only by viser's DOM and Mantine's class names. Every selector on
// those names is in SEL below, so a viser upgrade that renames one is fixed here.
//
// CFG (set by page.py before this text): stop (the RUN-STOP button's id), pick (the hidden link box's id),
// lightLabel (the light-mode checkbox's label), lightFrameMs.
(function (CFG) {
  if (window.__retaskPage) { return; }
  window.__retaskPage = 1;

  var SEL = {
    // viser 1.1 / Mantine 7: each labelled input sits in a Flex row with its <label for=id>
    row: 'div.mantine-Flex-root',
    stopButton: "button[id='" + CFG.stop + "']",
    pickLabel: "label[for='" + CFG.pick + "']",
    checkbox: 'input[type=checkbox]',
    // our own markers (console/gui/text.py, obligations.py, editor.py)
    obligation: '[data-retask-ob]',
    obligations: '[data-testid=retask-obligations]',
    selectedRow: 'tr[data-selected=true]',
    resultEnd: '[data-testid=retask-result-end]',
  };

  // ---- styles: the pinned RUN-STOP (over the scene's bottom-left corner, outside the scrolling panel;
  // viser's notifications take the top-left), the hidden link box, the clickable rows
  var css =
    'div:has(> ' + SEL.stopButton + '){position:fixed;bottom:16px;left:16px;z-index:1000;width:230px;' +
    'padding:0!important;margin:0!important}' +
    SEL.stopButton + '{--button-height:52px;height:52px;font-size:18px;box-shadow:0 2px 8px rgba(0,0,0,.35)}' +
    'div:has(> ' + SEL.row + ' ' + SEL.pickLabel + '){display:none!important}' +
    SEL.obligation + '{cursor:pointer}' + SEL.obligation + ':hover{background:#f6e3f6}';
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
  // while it is ticked draw at most one frame every lightFrameMs
  var raf0 = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = function (cb) {
    if (window.__retaskLight) { return setTimeout(function () { raf0(cb); }, CFG.lightFrameMs); }
    return raf0(cb);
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
  var lightBox = function () {
    var f = Array.from(document.querySelectorAll(SEL.row)).find(function (d) {
      var l = d.querySelector('label');
      return l && l.textContent.trim() == CFG.lightLabel;
    });
    return f && f.querySelector(SEL.checkbox);
  };
  setInterval(function () {
    var b = lightBox();
    if (!b) { return; }
    if (auto && !autoDone) { autoDone = true; if (!b.checked) { b.click(); } }
    window.__retaskLight = b.checked;
  }, 300);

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
