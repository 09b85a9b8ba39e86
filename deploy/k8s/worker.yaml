# Workers: one pool child per core. KEDA (keda.yaml) sets the replica count from the queue length.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: abstand-worker
  labels: {app.kubernetes.io/name: abstand, app.kubernetes.io/component: worker}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: abstand, app.kubernetes.io/component: worker}
  template:
    metadata:
      labels: {app.kubernetes.io/name: abstand, app.kubernetes.io/component: worker}
    spec:
      # A running job finishes on a scale-down (up to the soft time limit); a kill is survived anyway
      # (acks_late + the lease watchdog give the job to another worker).
      terminationGracePeriodSeconds: 1800
      containers:
        - name: worker
          image: abstand:latest
          command: ["abstand", "worker", "--concurrency", "2"]
          envFrom:
            - configMapRef: {name: abstand-config}
            - secretRef: {name: abstand-secrets}
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {memory: 8Gi}
