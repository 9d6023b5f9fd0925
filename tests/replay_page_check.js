// Runs a hil.replay page's script under node with a recording stub for the canvas and the DOM (no
// browser here): it must run to the end without an exception. Prints the texts it drew, one a line.
const fs = require('fs');
const html = fs.readFileSync(process.argv[2], 'utf8');
const js = html.slice(html.indexOf('<script>') + 8, html.lastIndexOf('</script>'));
const texts = [];
function ctx() {
  return new Proxy({}, {
    get: (t, k) => (k in t ? t[k] : (...a) => { if (k === 'fillText') texts.push(String(a[0])); }),
    set: (t, k, v) => { t[k] = v; return true; },
  });
}
const els = {};
function el(id) {
  if (!els[id]) els[id] = { id, getContext: () => ctx(), style: {}, innerHTML: '', value: 0, max: 0, textContent: '' };
  return els[id];
}
global.document = { getElementById: el, createElement: () => ({ getContext: () => ctx() }) };
global.location = { search: '?t=3' };
global.requestAnimationFrame = () => {};
eval(js);
texts.push('LEGEND ' + els.legend.innerHTML);
console.log(texts.join('\n'));
