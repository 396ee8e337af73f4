// The live feed: a WebSocket to the console that reconnects on its own (backoff 0.5 s -> 5 s),
// and the banner that says what is down (the console, the router, the fusion service).

export class LiveLink {
  constructor(onMessage, onState) {
    this.onMessage = onMessage; this.onState = onState;
    this.delayMs = 500; this.connects = 0; this.state = "connecting";
    this.open();
  }

  open() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(`${proto}//${location.host}/ws`);
    this.ws = ws;
    ws.onopen = () => { this.delayMs = 500; this.connects++; this._set("open"); };
    ws.onmessage = (ev) => this.onMessage(JSON.parse(ev.data));
    ws.onclose = (ev) => {
      if (ev.code === 4401) { location.href = "/login"; return; }
      this._set("closed");
      setTimeout(() => this.open(), this.delayMs);
      this.delayMs = Math.min(5000, this.delayMs * 2);
    };
  }

  _set(s) { this.state = s; this.onState(s); }
}

// banner text for the link state and the health record; null when everything is up
export function bannerText(linkState, health) {
  if (linkState !== "open") return ["bad", "Console connection lost: reconnecting…"];
  if (!health) return null;
  if (health.router_connected === false) return ["bad", "Zenoh router unreachable: the picture is frozen (reconnecting)"];
  if (health.fusion_alive === false) return ["bad", "Fusion service not running: no new tracks or alerts"];
  const off = Object.entries(health.sensors || {}).filter(([, s]) => s.state === "offline").map(([id]) => id);
  if (off.length) return ["warn", `Sensors offline: ${off.join(", ")}`];
  return null;
}
