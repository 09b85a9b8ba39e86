# The API: stateless, scale it by replicas. /metrics is service-wide (counts live in Redis), so
# Prometheus may scrape any one replica.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: abstand-api
  labels: {app.kubernetes.io/name: abstand, app.kubernetes.io/component: api}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: abstand, app.kubernetes.io/component: api}
  template:
    metadata:
      labels: {app.kubernetes.io/name: abstand, app.kubernetes.io/component: api}
    spec:
      containers:
        - name: api
          image: abstand:latest
          command: ["abstand", "api", "--host", "0.0.0.0", "--port", "8000"]
          ports: [{name: http, containerPort: 8000}]
          envFrom:
            - configMapRef: {name: abstand-config}
            - secretRef: {name: abstand-secrets}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 10
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 20
          resources:
            requests: {cpu: 250m, memory: 512Mi}
            limits: {memory: 1Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: abstand-api
  labels: {app.kubernetes.io/name: abstand, app.kubernetes.io/component: api}
  annotations:
    prometheus.io/scrape: "true"
    prometheus.io/path: /metrics
    prometheus.io/port: "8000"
spec:
  selector: {app.kubernetes.io/name: abstand, app.kubernetes.io/component: api}
  ports: [{name: http, port: 80, targetPort: http}]
